"""The documentation runs: every code block of README.md and docs/*.md that is a command or
Python is executed, every relative link points to a file that exists.

How a block says what it is (the word after the opening fence):

- ```sh: commands. The blocks of one page run in order, as one bash script each
  (``set -euo pipefail``), in a scratch folder of that page holding a copy of examples/; later
  blocks see what earlier ones wrote. ``attnplan`` is the repo's CLI under this interpreter.
- ```python: Python, run in the same scratch folder, in order with the page's sh blocks.
- ```sh no-run: REASON (or python no-run: REASON): shown, not run; the reason (hardware, a
  network broker, a cluster, a browser) must be given and is printed by the test.
- ```yaml file=NAME (or json file=NAME): a file the page's later blocks use; written into the
  scratch folder at its place in the order. Other yaml blocks must parse as YAML.
- ```text and ```json: output, synopses and excerpts, not run.

A block without a word is an error: the reader must be told what it is. Each block is a test
of its own, named by file and line; a block runs after the earlier blocks of its page (run
once per process, so with xdist a worker re-runs the prefix of a page it needs).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml


def _root() -> Path:
    here = Path(__file__).resolve().parent
    while not (here / "pyproject.toml").exists():
        here = here.parent
    return here


ROOT = _root()
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
RUN = {"sh", "python"}
SHOWN = {"text", "json", "yaml"}
BLOCK_TIMEOUT = 300  # seconds: a block that hangs fails alone


@dataclass(frozen=True)
class Block:
    page: Path
    line: int  # of the opening fence, 1-based
    lang: str
    options: str  # the rest of the info string
    text: str

    @property
    def name(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"

    @property
    def no_run(self) -> str | None:
        """The reason given after ``no-run:``, or None for a block that runs."""
        match = re.match(r"no-run\b:?\s*(.*)", self.options)
        return match.group(1).strip() if match else None

    @property
    def file(self) -> str | None:
        match = re.match(r"file=(\S+)", self.options)
        return match.group(1) if match else None

    @property
    def runs(self) -> bool:
        return self.lang in RUN and self.no_run is None


def blocks_of(page: Path) -> list[Block]:
    blocks, lines = [], page.read_text().splitlines()
    k = 0
    while k < len(lines):
        opening = re.match(r"^(\s*)(```+)(.*)$", lines[k])
        if not opening:
            k += 1
            continue
        indent, fence, info = opening.groups()
        body, j = [], k + 1
        while j < len(lines) and not re.match(rf"^\s*{fence}\s*$", lines[j]):
            body.append(lines[j][len(indent):] if lines[j].startswith(indent) else lines[j])
            j += 1
        lang, _, options = info.strip().partition(" ")
        blocks.append(Block(page, k + 1, lang, options.strip(), "\n".join(body) + "\n"))
        k = j + 1
    return blocks


ALL_BLOCKS = [block for page in PAGES for block in blocks_of(page)]


# --- the conventions ----------------------------------------------------------------------


@pytest.mark.parametrize("block", ALL_BLOCKS, ids=lambda b: b.name)
def test_every_block_says_what_it_is(block):
    assert block.lang in RUN | SHOWN, (
        f"{block.name}: a code block opens with ```{block.lang or ''}; use sh or python (run), "
        f"text, yaml or json (shown), or sh no-run: REASON")
    if block.no_run is not None:
        assert block.lang in RUN and block.no_run, f"{block.name}: 'no-run' needs a reason after it (no-run: needs an MQTT broker)"
    if block.file is not None:
        assert block.lang in {"yaml", "json"}, f"{block.name}: only yaml and json blocks can be files"
    if block.lang == "yaml":
        yaml.safe_load(block.text)  # an excerpt of a problem or config file is still YAML


# --- running them -------------------------------------------------------------------------


class Scratch:
    """A page's scratch folder and how far its blocks have run in this process."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.done = 0  # blocks of the page run (or written) so far
        self.failed: str | None = None


_SCRATCH: dict[Path, Scratch] = {}


# `attnplan` in the blocks is this checkout's CLI under this interpreter. Each call is a real
# process, forked from a server that has imported attnplan and its solvers once (importing
# OR-Tools, numba's kernels and matplotlib is most of a small command's time); a command
# that cannot reach the server runs as `python -m attnplan`.
SERVER = r"""
import json, os, signal, socket, sys
sys.argv = ["attnplan"]
import importlib
from attnplan.cli import main
for module in ("planning.planner", "planning.shared_map", "check", "execution.simulate", "execution.controller",
               "plotting.figures", "plotting.html", "plotting.animation", "experiments.sweep", "experiments.report"):
    try:  # what the commands import; a module renamed is merely imported later, by its command
        importlib.import_module("attnplan." + module)
    except ImportError:
        pass
path, warm, parent = os.environ["DOCS_SERVER"], os.environ["DOCS_WARM"], os.getppid()
main(["solve", os.path.join(warm, "figure4.yaml"), "-q", "-o", os.path.join(os.path.dirname(path), "warm.json")])
server = socket.socket(socket.AF_UNIX)
server.bind(path)
server.listen(16)
server.settimeout(0.5)
while True:
    try:
        while os.waitpid(-1, os.WNOHANG)[0]:
            pass
    except ChildProcessError:
        pass
    try:
        connection, _ = server.accept()
    except socket.timeout:
        if os.getppid() != parent:
            break  # the test session is gone
        continue
    connection.settimeout(None)
    message, fds, _, _ = socket.recv_fds(connection, 1 << 20, 3)
    pid = os.fork()
    if pid:
        connection.close()
        for fd in fds:
            os.close(fd)
        continue
    server.close()
    request = json.loads(message)
    for fd, target in zip(fds, (0, 1, 2)):
        os.dup2(fd, target)
        os.close(fd)
    os.setpgid(0, 0)
    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    connection.sendall(f"{os.getpid()}\n".encode())
    try:
        if "python" in request:  # a Python block: the script, as `python SCRIPT` would run it
            sys.argv = [request["python"]]
            sys.path[0] = os.path.dirname(request["python"])
            with open(request["python"]) as script:
                exec(compile(script.read(), request["python"], "exec"), {"__name__": "__main__"})
            code = 0
        else:
            sys.argv = ["attnplan", *request["argv"]]
            code = main(request["argv"])
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 0 if exc.code is None else 1
    except BaseException:
        import traceback
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    connection.sendall(f"{code}\n".encode())
    os._exit(code)
"""

CLIENT = r"""
import json, os, signal, socket, sys
argv = sys.argv[1:]
python = argv[1] if argv[:1] == ["--python"] else None
try:
    client = socket.socket(socket.AF_UNIX)
    client.connect(os.environ["DOCS_SERVER"])
except OSError:
    os.execv(sys.executable, [sys.executable, python] if python else [sys.executable, "-m", "attnplan", *argv])
request = {"argv": argv, "cwd": os.getcwd(), "env": dict(os.environ)}
if python:
    request["python"] = os.path.abspath(python)
socket.send_fds(client, [json.dumps(request).encode()], [0, 1, 2])
reply = client.makefile("r")
pid = int(reply.readline() or 0)
def forward(number, frame):
    if pid:
        os.killpg(pid, number)
for number in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
    signal.signal(number, forward)
code = reply.readline()
sys.exit(int(code) if code.strip() else 1)
"""


@pytest.fixture(scope="session")
def shim(tmp_path_factory) -> dict[str, str]:
    """The environment the blocks run in: ``attnplan`` on PATH, as described above."""
    folder = tmp_path_factory.mktemp("bin")
    (folder / "client.py").write_text(CLIENT)
    script = folder / "attnplan"
    script.write_text(f'#!/bin/sh\nexec "{sys.executable}" -S "{folder / "client.py"}" "$@"\n')
    script.chmod(0o755)
    env = dict(os.environ)
    env["PATH"] = f"{folder}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT / "src"), env.get("PYTHONPATH")]))
    env["MPLBACKEND"] = "Agg"
    env.pop("ATTNPLAN_DEBUG", None)
    # A short path: AF_UNIX addresses are limited to about 100 bytes.
    env["DOCS_SERVER"] = os.path.join(tempfile.mkdtemp(prefix="attnplan-docs-"), "cli")
    env["DOCS_WARM"] = str(ROOT / "examples")
    server = subprocess.Popen([sys.executable, "-c", SERVER], env=env, stdin=subprocess.DEVNULL,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    while not os.path.exists(env["DOCS_SERVER"]) and server.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    yield env
    server.terminate()
    try:
        server.wait(timeout=10)
    except subprocess.TimeoutExpired:
        server.kill()
    shutil.rmtree(os.path.dirname(env["DOCS_SERVER"]), ignore_errors=True)


def _scratch(page: Path, tmp_path_factory) -> Scratch:
    if page not in _SCRATCH:
        folder = tmp_path_factory.mktemp(re.sub(r"\W", "-", page.stem))
        shutil.copytree(ROOT / "examples", folder / "examples")
        _SCRATCH[page] = Scratch(folder)
    return _SCRATCH[page]


class BlockFailed(Exception):
    """A block that did not run through: the message names the file and line."""


def _run_sh(block: Block, folder: Path, env: dict[str, str]) -> None:
    script = "set -euo pipefail\n" + block.text
    with subprocess.Popen(["bash", "-c", script], cwd=folder, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True, start_new_session=True) as process:
        try:
            stdout, stderr = process.communicate(timeout=BLOCK_TIMEOUT)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGTERM)
            stdout, stderr = process.communicate()
            raise BlockFailed(f"{block.name}: still running after {BLOCK_TIMEOUT} s\n{block.text}\n{stdout}\n{stderr}")
    if process.returncode != 0:
        raise BlockFailed(f"{block.name}: exit {process.returncode}\n{textwrap.indent(block.text, '    ')}\n"
                             f"--- stdout\n{stdout[-4000:]}\n--- stderr\n{stderr[-4000:]}")


def _run_python(block: Block, folder: Path, env: dict[str, str]) -> None:
    # As `python SCRIPT` would run it (through the warm server); the padding keeps a
    # traceback's line numbers those of the markdown file.
    script = folder / f".block-{block.line}.py"
    script.write_text("\n" * (block.line) + block.text)
    client = Path(env["PATH"].split(os.pathsep)[0]) / "client.py"
    done = subprocess.run([sys.executable, "-S", str(client), "--python", str(script)], cwd=folder, env=env,
                          stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=BLOCK_TIMEOUT)
    if done.returncode != 0:
        stderr = done.stderr.replace(str(script), str(block.page.relative_to(ROOT)))
        raise BlockFailed(f"{block.name}: the Python block failed\n--- stdout\n{done.stdout[-4000:]}\n--- stderr\n{stderr[-4000:]}")


def _play(block: Block, folder: Path, env: dict[str, str]) -> None:
    if block.file is not None:
        (folder / block.file).parent.mkdir(parents=True, exist_ok=True)
        (folder / block.file).write_text(block.text)
    elif not block.runs:
        return
    elif block.lang == "sh":
        _run_sh(block, folder, env)
    else:
        _run_python(block, folder, env)


RUNNABLE = [block for block in ALL_BLOCKS if block.runs]
NOT_RUN = [block for block in ALL_BLOCKS if block.lang in RUN and block.no_run is not None]


@pytest.mark.parametrize("block", RUNNABLE, ids=lambda b: b.name)
def test_block_runs(block, shim, tmp_path_factory):
    scratch = _scratch(block.page, tmp_path_factory)
    page_blocks = blocks_of(block.page)
    target = next(k for k, b in enumerate(page_blocks) if b.line == block.line)
    # The page's earlier blocks first (each once per process), then this one.
    while scratch.done <= target:
        if scratch.failed is not None:
            pytest.fail(f"{block.name}: not run, an earlier block of the page failed: {scratch.failed}", pytrace=False)
        earlier = page_blocks[scratch.done]
        scratch.done += 1
        try:
            _play(earlier, scratch.folder, shim)
            continue
        except BlockFailed as exc:
            failure = str(exc)
        scratch.failed = earlier.name
        pytest.fail(failure, pytrace=False)


@pytest.mark.parametrize("block", NOT_RUN, ids=lambda b: b.name)
def test_blocks_not_run_say_why(block):
    # Shown in the report (-rs) with its reason, never silently.
    pytest.skip(f"{block.name}: not run: {block.no_run}")


# --- links and names ----------------------------------------------------------------------


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    inside, anchors = False, set()
    for line in page.read_text().splitlines():
        if line.lstrip().startswith("```"):
            inside = not inside
        elif not inside and (heading := re.match(r"^#+\s+(.*)", line)):
            anchors.add(_slug(heading.group(1)))
    return anchors


def _prose(page: Path) -> list[tuple[int, str]]:
    """The page's lines outside code blocks, numbered."""
    inside, lines = False, []
    for k, line in enumerate(page.read_text().splitlines(), 1):
        if line.lstrip().startswith("```"):
            inside = not inside
        elif not inside:
            lines.append((k, line))
    return lines


LINKS = [(page, k, target) for page in PAGES for k, line in _prose(page)
         for target in re.findall(r"\]\(([^)\s]+)\)", line)]


@pytest.mark.parametrize("page, line, target", LINKS, ids=[f"{p.relative_to(ROOT)}:{k}:{t}" for p, k, t in LINKS])
def test_relative_links_point_to_files(page, line, target):
    if re.match(r"^[a-z]+:", target):  # https:, mailto:
        return
    path, _, anchor = target.partition("#")
    file = (page.parent / path).resolve() if path else page
    where = f"{page.relative_to(ROOT)}:{line}: link {target}"
    assert file.exists(), f"{where}: no such file"
    assert ROOT in file.parents or file == ROOT, f"{where}: points outside the repository"
    if anchor and file.suffix == ".md":
        assert anchor in _anchors(file), f"{where}: {file.name} has no heading with the anchor #{anchor}"


def test_every_page_is_reachable_from_the_front_page():
    seen, todo = set(), [ROOT / "README.md"]
    while todo:
        page = todo.pop()
        if page in seen:
            continue
        seen.add(page)
        for _, line in _prose(page):
            for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", line):
                file = (page.parent / target).resolve()
                if file.suffix == ".md" and file.exists():
                    todo.append(file)
    assert set(PAGES) - seen == set(), f"pages no link leads to from README.md: {sorted(str(p.relative_to(ROOT)) for p in set(PAGES) - seen)}"


# Paths the docs name in backticks: they must exist (a renamed module must not leave the
# docs pointing at nothing). Relative to the repository, or to src/attnplan for modules.
_PATH = re.compile(r"`((?:src|tests|bench|docs|examples|attnplan|scheduling|planning|mapf|workspace|execution|plotting|experiments)/[\w./-]+)`")


def test_paths_named_in_the_docs_exist():
    files = {path.name for top in ("src", "tests", "bench", "docs") for path in (ROOT / top).rglob("*.py")}
    missing = []
    for page in PAGES:
        for k, line in _prose(page):
            for path in _PATH.findall(line):
                path = path.rstrip(".")
                if not any((base / path).exists() for base in (ROOT, ROOT / "src", ROOT / "src" / "attnplan")):
                    missing.append(f"{page.relative_to(ROOT)}:{k}: {path}")
            # a module named alone (`transport.py`): some file of the repository has that name
            missing += [f"{page.relative_to(ROOT)}:{k}: {name}" for name in re.findall(r"`([\w-]+\.py)`", line) if name not in files]
    assert missing == []


def test_python_names_in_the_docs_exist():
    """`attnplan.x.y` in the prose is a module, or a name in one."""
    import importlib

    missing = []
    for page in PAGES:
        for k, line in _prose(page):
            for dotted in re.findall(r"`(attnplan(?:\.\w+)+)(?:\(\))?`", line):
                parts, obj, error = dotted.split("."), None, None
                for cut in range(len(parts), 0, -1):
                    try:
                        obj = importlib.import_module(".".join(parts[:cut]))
                    except ImportError as exc:
                        error = exc
                        continue
                    try:
                        for attr in parts[cut:]:
                            obj = getattr(obj, attr)
                    except AttributeError as exc:
                        obj, error = None, exc
                    break
                if obj is None:
                    missing.append(f"{page.relative_to(ROOT)}:{k}: {dotted} ({error})")
    assert missing == []


def test_the_repo_stands_alone():
    """The docs cite nothing outside the repository (the paper is cited by its title)."""
    found = [f"{page.relative_to(ROOT)}:{k}" for page in PAGES for k, line in enumerate(page.read_text().splitlines(), 1)
             if re.search(r"PRIMER|\.\./shared", line)]
    assert found == []


# --- what the docs state about the code ---------------------------------------------------


def test_every_command_names_its_docs_page():
    from attnplan.cli import build_parser

    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices  # noqa: SLF001 - argparse keeps them here
    for name, sub in commands.items():
        subs = [(name, sub)]
        if sub._subparsers is not None:  # noqa: SLF001 - experiment table1/sweep/report
            subs += [(f"{name} {n}", s) for n, s in sub._subparsers._group_actions[0].choices.items()]  # noqa: SLF001
        for label, command in subs:
            pages = re.findall(r"docs/[\w-]+\.md|README\.md", command.format_help())
            assert pages, f"attnplan {label} --help names no docs page"
            for page in pages:
                assert (ROOT / page).exists(), f"attnplan {label} --help names {page}, which does not exist"
