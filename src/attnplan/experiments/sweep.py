"""Experiment sweeps: a YAML grid of scenarios x solvers x seeds, run on an engine, stored.

Three phases, each a plain function:

1. :func:`load_sweep` reads and strictly validates the configuration (one-line errors naming
   the file and the key) into a :class:`SweepConfig`;
2. :func:`expand_runs` turns it into :class:`RunSpec` s, one per combination, each with a key
   that hashes its canonical inputs and solver settings;
3. :func:`run_sweep` skips the keys already in the store, hands the rest to an engine
   (``engines.py``) and stores every result as it arrives.

:func:`execute_run` is what a worker does with one spec: generate the scenario exactly as
``attnplan generate --size WxH --robots M --operators P --seed S`` does (or ``attnplan
generate --map M --scen S --agents K``, or take a scenario file's data), then plan it through
the application layer as ``attnplan solve`` does (:func:`attnplan.planning.application.checked_plan`
with the run's solver, re-planning mode, time limit and seed). It never raises for a run
that goes wrong: an infeasible scenario, a solver without a plan or a
generator that cannot place the robots become a ``failed`` row with the message.
"""

from __future__ import annotations

import hashlib
import json
import socket
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..errors import AttnplanError, InputError
from ..files import MAX_FILE_BYTES, read_bytes
# One validator: the field checks (and their messages) of problem files, used here too.
from ..io import MAX_AGENTS, _Fields, kind_of, plan_to_data, problem_from_data, read_document
from ..model import Problem, Scenario
from ..planning.application import MODE_SOLVERS, PlanRequest, checked_plan, option_conflicts
from ..planning.planner import SOLVERS
from ..workspace.generate import random_scenario_data, scen_scenario_data
from ..workspace.movingai import MAX_MAP_BYTES, parse_map
from ..workspace.scen import parse_scen, scen_agents
from ..planning.replan import REPLAN_MODES
from .engines import ENGINES, SchedulerLost
from .store import ResultStore

CONFIG_KEYS = {
    "name", "description", "generator", "scenarios", "robots", "agents", "operators", "solvers", "replan",
    "methods", "seeds", "time_limit", "exact_workers", "samples",
}
GENERATOR_KEYS = {"size", "dangerous", "obstacles", "connectivity", "collisions", "map", "scen"}
GENERATOR_DEFAULTS = {"dangerous": 4, "obstacles": 4, "connectivity": 8}
# The first K rows of a Moving AI scenario on its map, as `attnplan generate --scen` (no
# dangerous rectangles unless asked for).
SCEN_DEFAULTS = {"dangerous": 0, "connectivity": 8}
# What is read of generator.map and generator.scen (as problem files read them).
SCEN_FILES = {"map": ("map file", MAX_MAP_BYTES), "scen": ("scenario file", MAX_FILE_BYTES)}
# Shipped configurations, found by name: `attnplan experiment sweep table1`.
SHIPPED = "configs"
# Bumped when execute_run would compute a different answer for the same key.
RUN_FORMAT = 1
# The format of runs of robots with bodies that re-plan with exact or with the paper's RRT*:
# before it, their exact_workers and samples did not reach the re-planning mode's scheduling
# calls (CP-SAT ran with its default workers, RRT* with 25000 samples), so their answers may
# differ from a format-1 run of the same settings: they get keys of their own.
RUN_FORMAT_BODIES_REPLANNED = 2
# Seeds are numpy/solver seeds: below 2**31. A sweep has at most this many runs (its keys
# are held in memory, and one SQLite file holds it); split a bigger grid into several sweeps.
SEED_LIMIT = 2**31
MAX_RUNS = 1_000_000


@dataclass(frozen=True)
class Method:
    """A scheduler and a re-planning mode (``replan='none'``: shortest routes only)."""

    solver: str
    replan: str


@dataclass(frozen=True)
class SweepConfig:
    """A validated sweep: every combination of the lists is one run."""

    name: str
    path: Path
    methods: tuple[Method, ...]
    seeds: tuple[int, ...]
    time_limit: float
    exact_workers: int
    samples: int
    robots: tuple[int, ...] = ()
    operators: tuple[int, ...] = ()
    size: tuple[int, int] | None = None
    generator: Mapping[str, int] = field(default_factory=dict)
    scenarios: tuple[Path, ...] = ()
    description: str = ""
    # generator.map and generator.scen: the first K rows of the scenario file, K in agents.
    scen: ScenSource | None = None
    agents: tuple[int, ...] = ()

    def as_data(self) -> dict[str, Any]:
        """Plain data, as recorded with the sweep in the store."""
        data: dict[str, Any] = {
            "name": self.name,
            "methods": [{"solver": m.solver, "replan": m.replan} for m in self.methods],
            "seeds": list(self.seeds),
            "time_limit": self.time_limit,
            "exact_workers": self.exact_workers,
            "samples": self.samples,
        }
        if self.size is not None:
            data["generator"] = {"size": f"{self.size[0]}x{self.size[1]}", **self.generator}
            data["robots"] = list(self.robots)
        elif self.scen is not None:
            data["generator"] = {"map": str(self.scen.map), "scen": str(self.scen.scen), **self.generator}
            data["agents"] = list(self.agents)
        else:
            data["scenarios"] = [str(p) for p in self.scenarios]
        if self.operators:
            data["operators"] = list(self.operators)
        return data


@dataclass(frozen=True)
class ScenSource:
    """A sweep's Moving AI map and scenario file (paths as resolved against the config file),
    with the sha256 of their bytes: a run's key names the files' contents, not where they are."""

    map: Path
    scen: Path
    map_sha256: str
    scen_sha256: str


@dataclass(frozen=True)
class RunSpec:
    """One run, everything a worker on another machine needs (scenario files travel as data)."""

    key: str
    sweep: str
    scenario: Mapping[str, Any]
    settings: Mapping[str, Any]

    @property
    def label(self) -> str:
        s = self.scenario
        if s["kind"] == "scen":
            return f"{s['scen']} agents {s['agents']} operators {s['operators']} seed {self.settings['seed']}"
        where = s["file"] if s["kind"] == "file" else f"{s['size'][0]}x{s['size'][1]}"
        return f"{where} robots {s.get('robots', '?')} operators {s.get('operators', '?')} seed {self.settings['seed']}"


@dataclass(frozen=True)
class SweepProgress:
    """Reported after every stored run (and once at the start)."""

    done: int            # runs stored for this sweep, including those stored before
    total: int
    skipped: int         # already stored when this invocation started
    failed: int          # failed runs stored by this invocation
    elapsed: float       # seconds since this invocation started running
    finished_now: int    # runs finished by this invocation


@dataclass(frozen=True)
class SweepOutcome:
    total: int
    skipped: int         # already stored when this invocation started
    stored: int          # stored by this invocation (this driver) only
    failed: int          # of those, failed runs
    seconds: float
    stored_elsewhere: int = 0  # finished here, but another driver of the same runs stored them first


# -- 1. configuration ---------------------------------------------------------------------
def shipped_configs() -> list[str]:
    """Names of the configurations that ship with attnplan."""
    folder = resources.files(__package__).joinpath(SHIPPED)
    return sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml"))


def resolve_config(name_or_path: str) -> Path:
    """A file path as given, or the shipped configuration of that name."""
    path = Path(name_or_path)
    if path.exists() or path.suffix in (".yaml", ".yml", ".json") or "/" in name_or_path:
        return path
    if name_or_path in shipped_configs():
        return Path(str(resources.files(__package__).joinpath(SHIPPED, f"{name_or_path}.yaml")))
    raise InputError(f"{name_or_path}: no such file, nor a shipped sweep ({', '.join(shipped_configs())})")


def load_sweep(path: str | Path) -> SweepConfig:
    """Read and validate a sweep configuration file (YAML, or JSON by extension).

    Raises
    ------
    InputError
        With one line naming the file and the key.
    """
    path = Path(path)
    data = read_document(path)
    return sweep_from_data(data, path)


def sweep_from_data(data: Any, path: Path) -> SweepConfig:
    """Validate parsed configuration data (``path`` names it in errors, and anchors scenario files)."""

    fields = _Fields(path)
    fail = fields.fail
    if not isinstance(data, Mapping):
        raise InputError(f"{path}: a sweep configuration must be a mapping of keys to values")
    fields.mapping(data, "", CONFIG_KEYS, set())
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        raise fail("name", "required, a non-empty text naming the sweep")
    if ("generator" in data) == ("scenarios" in data):
        raise InputError(f"{path}: give exactly one of 'generator' (random environments) and 'scenarios' (files)")

    def int_list(key: str, minimum: int, *, required: bool) -> tuple[int, ...]:
        if key not in data:
            if required:
                raise fail(key, "required: a list of whole numbers")
            return ()
        value = data[key]
        if isinstance(value, int) and not isinstance(value, bool):
            value = [value]
        if not isinstance(value, list) or not value:
            raise fail(key, f"must be a non-empty list of whole numbers, not {kind_of(value)}")
        out = [fields.integer(v, f"{key}[{i}]", minimum=minimum) for i, v in enumerate(value)]
        if len(set(out)) != len(out):
            raise fail(key, "lists a value twice")
        return tuple(out)

    def name_list(key: str, allowed: Sequence[str], default: Sequence[str] | None) -> tuple[str, ...]:
        if key not in data:
            if default is None:
                raise fail(key, f"required: a list of {', '.join(allowed)}")
            return tuple(default)
        value = data[key]
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, list) or not value:
            raise fail(key, f"must be a non-empty list, not {kind_of(value)}")
        for i, v in enumerate(value):
            if v not in allowed:
                raise fail(f"{key}[{i}]", f"unknown {kind_of(v) if not isinstance(v, str) else repr(v)}; choose from {', '.join(allowed)}")
        if len(set(value)) != len(value):
            raise fail(key, "lists a value twice")
        return tuple(value)

    # Methods: the product solvers x replan, or an explicit list (Table I is not a product).
    solvers = sorted(SOLVERS)
    if "methods" in data:
        for key in ("solvers", "replan"):
            if key in data:
                raise fail(key, "give either 'methods' or 'solvers'/'replan', not both")
        raw = data["methods"]
        if not isinstance(raw, list) or not raw:
            raise fail("methods", f"must be a non-empty list of {{solver: ..., replan: ...}}, not {kind_of(raw)}")
        methods = []
        for i, entry in enumerate(raw):
            if not isinstance(entry, Mapping) or set(entry) - {"solver", "replan"} or "solver" not in entry:
                raise fail(f"methods[{i}]", "must be a mapping with 'solver' and optionally 'replan' (default none)")
            if entry["solver"] not in SOLVERS:
                raise fail(f"methods[{i}].solver", f"unknown {entry['solver']!r}; choose from {', '.join(solvers)}")
            mode = entry.get("replan", "none")
            if mode not in REPLAN_MODES:
                raise fail(f"methods[{i}].replan", f"unknown {mode!r}; choose from {', '.join(REPLAN_MODES)}")
            methods.append(Method(entry["solver"], mode))
        if len(set(methods)) != len(methods):
            raise fail("methods", "lists a method twice")
    else:
        methods = [Method(s, r) for s in name_list("solvers", solvers, None) for r in name_list("replan", REPLAN_MODES, ("none",))]
    for method in methods:
        key = "methods" if "methods" in data else "replan"
        # A sweep names paper's judge itself (rrt, not auto), so that its tables say which solver ran.
        if method.replan == "paper" and method.solver != "rrt":
            raise fail(key, f"replan 'paper' always schedules with Attention RRT* (the paper's judge): pair it with solver rrt, not {method.solver}")
        if method.solver not in MODE_SOLVERS[method.replan]:
            *first, last = MODE_SOLVERS[method.replan]
            raise fail(key, f"replan {method.replan!r} schedules with {', '.join(first)} or {last}, not {method.solver}")

    seeds_raw = data.get("seeds", [0])
    if isinstance(seeds_raw, Mapping):
        if set(seeds_raw) != {"start", "count"} or not all(isinstance(v, int) and not isinstance(v, bool) for v in seeds_raw.values()):
            raise fail("seeds", "a mapping must be {start: S, count: N} with whole numbers")
        if seeds_raw["count"] < 1 or seeds_raw["start"] < 0:
            raise fail("seeds", "needs start >= 0 and count >= 1")
        if seeds_raw["start"] + seeds_raw["count"] > SEED_LIMIT:
            raise fail("seeds", f"start + count must be at most {SEED_LIMIT} (seeds are below {SEED_LIMIT}), not {seeds_raw['start'] + seeds_raw['count']}")
        if seeds_raw["count"] > MAX_RUNS:
            raise fail("seeds", f"count {seeds_raw['count']} is more than a sweep may run ({MAX_RUNS} runs); split it into several sweeps")
        data = {**data, "seeds": list(range(seeds_raw["start"], seeds_raw["start"] + seeds_raw["count"]))}
    seeds = int_list("seeds", 0, required=False) or (0,)
    if max(seeds) >= SEED_LIMIT:
        raise fail("seeds", f"seeds must be below {SEED_LIMIT}")

    time_limit = fields.number(data.get("time_limit", 10.0), "time_limit", positive=True)
    exact_workers = fields.integer(data.get("exact_workers", 1), "exact_workers", minimum=1)
    samples = fields.integer(data.get("samples", 25_000), "samples", minimum=1)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise fail("description", f"must be a text, not {kind_of(description)}")

    common = dict(
        name=name, path=path, methods=tuple(methods), seeds=seeds, time_limit=float(time_limit),
        exact_workers=exact_workers, samples=samples, description=description,
    )
    if "generator" in data:
        generator = fields.mapping(data["generator"], "generator", GENERATOR_KEYS, set())
        if "map" in generator or "scen" in generator:
            return _scen_sweep(data, generator, fields, common, int_list)
        if "agents" in data:
            raise fail("agents", "applies to generator.scen only (the first K rows of a Moving AI scenario file); random environments sweep robots")
        size = _parse_size(generator.get("size", "40x40"), fields)
        options = dict(GENERATOR_DEFAULTS)
        for key in ("dangerous", "obstacles"):
            if key in generator:
                options[key] = fields.integer(generator[key], f"generator.{key}", minimum=0)
        if "connectivity" in generator:
            options["connectivity"] = _connectivity(generator, fields)
        # Robots kept apart, by default (issue 12). Part of a run's identity only when true,
        # so that the keys of runs without bodies (Table I's, and every sweep stored before
        # bodies were the default) stay what they were.
        if fields.boolean(generator.get("collisions", True), "generator.collisions"):
            options["collisions"] = True
        config = SweepConfig(
            **common, robots=int_list("robots", 1, required=True), operators=int_list("operators", 0, required=True),
            size=size, generator=options,
        )
        return _check_size(config)
    for key in ("robots", "agents"):
        if key in data:
            raise fail(key, "applies to generated environments only; scenario files list their own robots")
    files = data["scenarios"]
    if isinstance(files, str):
        files = [files]
    if not isinstance(files, list) or not files or not all(isinstance(f, str) and f.strip() for f in files):
        raise fail("scenarios", "must be a non-empty list of problem or scenario file names")
    scenarios = tuple(f if Path(f).is_absolute() else path.parent / f for f in map(Path, files))
    if len(set(scenarios)) != len(scenarios):
        raise fail("scenarios", "lists a file twice")
    return _check_size(SweepConfig(**common, operators=int_list("operators", 0, required=False), scenarios=scenarios))


def _connectivity(generator: Mapping[str, Any], fields: _Fields) -> int:
    connectivity = fields.integer(generator["connectivity"], "generator.connectivity", minimum=4)
    if connectivity not in (4, 8):
        raise fields.fail("generator.connectivity", f"must be 4 or 8, not {connectivity}")
    return connectivity


def _scen_sweep(data: Mapping[str, Any], generator: Mapping[str, Any], fields: _Fields, common: dict[str, Any], int_list) -> SweepConfig:
    """``generator: {map, scen}`` with ``agents``: the first K rows of a Moving AI scenario
    file on its map. Both files are read and every run's rows checked here, before anything
    runs: the longest prefix (the largest K) covers the others."""
    fail = fields.fail
    for key in ("map", "scen"):
        if key not in generator:
            other = "scen" if key == "map" else "map"
            raise fail("generator", f"'map' and 'scen' go together: the first K rows of a Moving AI scenario file (generator.{other}) on its map (missing generator.{key})")
    for key in ("size", "obstacles"):
        if key in generator:
            raise fail(f"generator.{key}", "does not apply with generator.map: the map has its own size and obstacles")
    if "robots" in data:
        raise fail("robots", "with generator.scen, sweep agents (the first K rows of the scenario file) instead of robots")
    options: dict[str, Any] = dict(SCEN_DEFAULTS)
    if "dangerous" in generator:
        options["dangerous"] = fields.integer(generator["dangerous"], "generator.dangerous", minimum=0)
    if "connectivity" in generator:
        options["connectivity"] = _connectivity(generator, fields)
    options["collisions"] = fields.boolean(generator.get("collisions", True), "generator.collisions")
    agents = int_list("agents", 1, required=True)
    if max(agents) > MAX_AGENTS:
        raise fail("agents", f"at most {MAX_AGENTS} rows of a scenario file, not {max(agents)}")
    operators = int_list("operators", 0, required=True)
    files = {}
    for key, (what, limit) in SCEN_FILES.items():
        raw = generator[key]
        if not isinstance(raw, str) or not raw.strip():
            raise fail(f"generator.{key}", f"must be the name of a {what}, not {kind_of(raw)}")
        file = Path(raw) if Path(raw).is_absolute() else fields.path.parent / raw  # as scenario files: next to the config
        try:
            content = read_bytes(file, what, limit=limit)
        except InputError as exc:
            raise fail(f"generator.{key}", str(exc)) from None
        files[key] = (file, content)
    (map_path, map_bytes), (scen_path, scen_bytes) = files["map"], files["scen"]
    try:
        try:
            grid = parse_map(map_bytes.decode("ascii"), str(map_path), options["connectivity"])
        except UnicodeDecodeError:
            raise InputError(f"{map_path}: not a text map file") from None
    except InputError as exc:
        raise fail("generator.map", str(exc)) from None
    try:
        rows = parse_scen(scen_bytes.decode("utf-8", "replace"), str(scen_path))
    except InputError as exc:
        raise fail("generator.scen", str(exc)) from None
    if max(agents) > len(rows):
        raise fail("agents", f"{max(agents)} rows asked for, but generator.scen {scen_path} has only {len(rows)}")
    try:
        scen_agents(rows, max(agents), grid, str(scen_path))
    except InputError as exc:
        raise fail("generator.scen", str(exc)) from None
    source = ScenSource(map_path, scen_path, hashlib.sha256(map_bytes).hexdigest(), hashlib.sha256(scen_bytes).hexdigest())
    return _check_size(SweepConfig(**common, operators=operators, generator=options, scen=source, agents=agents))


def planned_runs(config: SweepConfig) -> int:
    """How many runs :func:`expand_runs` will give, without building them."""
    if config.size is not None:
        environments = len(config.robots) * len(config.operators)
    elif config.scen is not None:
        environments = len(config.agents) * len(config.operators)
    else:
        environments = len(config.scenarios) * max(1, len(config.operators))
    return environments * len(config.seeds) * len(config.methods)


def _check_size(config: SweepConfig) -> SweepConfig:
    total = planned_runs(config)
    if total > MAX_RUNS:
        raise InputError(f"{config.path}: the grid has {total} runs, more than a sweep may run ({MAX_RUNS}); split it into several sweeps")
    return config


def _parse_size(value: Any, fields: _Fields) -> tuple[int, int]:
    # io.py has no WIDTHxHEIGHT parser (cli.py's --size has its own); the numbers go through
    # the same whole-number check as every other field.
    where = "generator.size"
    if isinstance(value, str) and value.lower().count("x") == 1 and all(p.strip().isdigit() for p in value.lower().split("x")):
        width, height = (int(v) for v in value.lower().split("x"))
    elif isinstance(value, list) and len(value) == 2:
        width, height = (fields.integer(v, where, minimum=2) for v in value)
    else:
        raise fields.fail(where, f"must be WIDTHxHEIGHT such as 40x40, not {kind_of(value)}")
    if not (2 <= width <= 4096 and 2 <= height <= 4096):
        raise fields.fail(where, f"width and height must be in 2..4096, not {value}")
    return width, height


# -- 2. expansion into runs ----------------------------------------------------------------
def canonical_hash(data: Any) -> str:
    """sha256 of canonical JSON (sorted keys, no spaces): the same data, the same hash."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def run_settings(config: SweepConfig, method: Method, seed: int) -> dict[str, Any]:
    """The solver settings of one run: only those that can change its answer."""
    settings: dict[str, Any] = {"solver": method.solver, "replan": method.replan, "time_limit": config.time_limit, "seed": seed}
    if method.solver == "exact":  # auto's CP-SAT phase keeps its own default
        settings["exact_workers"] = config.exact_workers
    if method.solver == "rrt" or method.replan == "paper":
        settings["samples"] = config.samples
    return settings


def run_key(scenario: Mapping[str, Any], settings: Mapping[str, Any], *, bodies: bool = False) -> str:
    """The run's identity: canonical inputs (generator parameters, or the file's content hash)
    and solver settings. The sweep's name is not part of it, so sweeps share finished runs.
    File names are not part of it either: a scenario file's data, a map's and a .scen file's
    contents are (by their hashes). ``bodies``: the scenario's robots are kept apart."""
    inputs = {k: v for k, v in scenario.items() if k not in ("data", "file", "map", "scen")}
    return canonical_hash({"format": run_format(settings, bodies=bodies), "inputs": inputs, "settings": dict(settings)})


def run_format(settings: Mapping[str, Any], *, bodies: bool) -> int:
    """:data:`RUN_FORMAT`, or :data:`RUN_FORMAT_BODIES_REPLANNED` for the runs it names."""
    replanned = settings["replan"] != "none" and ("exact_workers" in settings or settings["replan"] == "paper")
    return RUN_FORMAT_BODIES_REPLANNED if bodies and replanned else RUN_FORMAT


def expand_runs(config: SweepConfig) -> list[RunSpec]:
    """Every combination, in a stable order; scenario files are read (and validated) here."""
    runs = []
    if config.size is not None:
        # Robots with bodies get a start and a goal cell each: the generator refuses the
        # draws that older versions accepted (their runs failed), so these keys are new.
        bodies = {"distinct_ends": True} if config.generator.get("collisions") else {}
        for robots in config.robots:
            for operators in config.operators:
                for seed in config.seeds:
                    scenario = {
                        "kind": "generated", "size": list(config.size), "robots": robots, "operators": operators,
                        "seed": seed, **config.generator, **bodies,
                    }
                    runs.extend(_runs_for(config, scenario, seed, bodies=bool(bodies)))
        return runs
    if config.scen is not None:
        source = config.scen
        for agents in config.agents:
            for operators in config.operators:
                for seed in config.seeds:
                    scenario = {
                        "kind": "scen", "map": str(source.map), "scen": str(source.scen), "map_sha256": source.map_sha256,
                        "scen_sha256": source.scen_sha256, "agents": agents, "operators": operators, "seed": seed,
                        **config.generator,
                    }
                    runs.extend(_runs_for(config, scenario, seed, bodies=bool(config.generator["collisions"])))
        return runs
    seen: dict[str, tuple[int, Path]] = {}
    for index, file in enumerate(config.scenarios):
        where = f"{config.path}: scenarios[{index}]"
        if not file.exists():
            raise InputError(f"{where}: {file}: no such file")
        try:
            data = read_document(file)
            problem = problem_from_data(data, file)  # fails here, in the main process, with the file's name
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None
        content = canonical_hash(data)
        if content in seen:
            first, other = seen[content]
            raise InputError(f"{where}: {file} has the same contents as scenarios[{first}] {other}; list it once")
        seen[content] = (index, file)
        if not isinstance(problem, Scenario) and any(m.replan != "none" for m in config.methods):
            raise InputError(f"{config.path}: scenarios[{index}]: {file} has no workspace, so only replan 'none' applies to it")
        for operators in config.operators or (problem.operators,):
            scenario_data = dict(data) if not config.operators else {**data, "operators": operators}
            scenario = {
                "kind": "file", "file": str(file), "sha256": canonical_hash(scenario_data), "data": scenario_data,
                "robots": len(problem.robots), "operators": operators,
            }
            for seed in config.seeds:
                runs.extend(_runs_for(config, scenario, seed, bodies=isinstance(problem, Scenario) and problem.collisions))
    keys = [r.key for r in runs]
    if len(set(keys)) != len(keys):  # files that differ only in operators, overridden to the same count
        raise InputError(f"{config.path}: scenarios: two files give the same run (they differ only in what 'operators' overrides)")
    return runs


def _runs_for(config: SweepConfig, scenario: dict[str, Any], seed: int, *, bodies: bool) -> list[RunSpec]:
    out = []
    for method in config.methods:
        settings = run_settings(config, method, seed)
        out.append(RunSpec(run_key(scenario, settings, bodies=bodies), config.name, scenario, settings))
    return out


# -- 3. one run (in a worker) ---------------------------------------------------------------
def scenario_data(spec: RunSpec) -> dict[str, Any]:
    """The problem data of a run: generated as ``attnplan generate`` does, or the file's."""
    s = spec.scenario
    if s["kind"] == "file":
        return dict(s["data"])
    if s["kind"] == "scen":
        # The files as the driver hashed them (a worker on another machine reads its own copy).
        for key, (what, limit) in SCEN_FILES.items():
            if hashlib.sha256(read_bytes(s[key], what, limit=limit)).hexdigest() != s[f"{key}_sha256"]:
                raise InputError(f"generator.{key}: {s[key]} differs from the file the sweep started with (its sha256 changed)")
        # The map named relative to its own folder, as `attnplan generate -o` writes it there.
        return scen_scenario_data(
            s["map"], s["scen"], s["agents"], s["operators"], rng=np.random.default_rng(s["seed"]),
            dangerous_regions=s["dangerous"], connectivity=s["connectivity"], collisions=s["collisions"],
            relative_to=Path(s["map"]).parent,
        )
    width, height = s["size"]
    return random_scenario_data(
        s["robots"], s["operators"], rng=np.random.default_rng(s["seed"]), width=width, height=height,
        dangerous_regions=s["dangerous"], obstacles=s["obstacles"], connectivity=s["connectivity"],
        collisions=bool(s.get("collisions")),
    )


def execute_run(spec: RunSpec) -> dict[str, Any]:
    """Run one spec and return its row for the store; failures are rows too, never exceptions."""
    started = time.monotonic()
    s, settings = spec.scenario, spec.settings
    row: dict[str, Any] = {
        "key": spec.key,
        "sweep": spec.sweep,
        "scenario": spec.label,
        "size": f"{s['size'][0]}x{s['size'][1]}" if s["kind"] == "generated" else None,
        # A scen run: the scenario file, and its first `agents` rows as the robots.
        "scenario_file": s["scen"] if s["kind"] == "scen" else s.get("file"),
        "robots": s["agents"] if s["kind"] == "scen" else s["robots"],
        "operators": s["operators"],
        "seed": settings["seed"],
        "solver": settings["solver"],
        "replan": settings["replan"],
        "time_limit": settings["time_limit"],
        "settings": json.dumps(dict(settings), sort_keys=True),
        "attnplan_version": __version__,
        "host": socket.gethostname(),
    }
    try:
        try:
            data = scenario_data(spec)
        except ValueError as exc:  # the generator could not place the robots
            raise InputError(f"generate: {exc}") from None
        row["inputs_hash"] = canonical_hash(data)
        # A scen run names its map relative to the map's folder; a file's, to the file's.
        anchor = Path(s["map"]).parent / Path(spec.label).name if s["kind"] == "scen" else spec.label
        plan = checked_plan(run_request(problem_from_data(data, anchor), settings))
    except AttnplanError as exc:
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
    except Exception as exc:  # noqa: BLE001 - a bug in one run must not end a sweep of thousands
        row.update(status="failed", error=f"internal error {type(exc).__name__}: {exc}")
    else:
        plan_data = plan_to_data(plan)
        timeless = {k: v for k, v in plan_data.items() if k != "stats"}
        row.update(
            status=plan.status,
            makespan=plan.makespan,
            lower_bound=plan.lower_bound,
            makespan_without_replanning=plan.stats.get("makespan_without_replanning"),
            time_saved=plan.stats.get("time_saved"),
            solver_seconds=plan.stats.get("seconds"),
            plan_hash=canonical_hash(timeless),
            plan=json.dumps(plan_data, sort_keys=True, separators=(",", ":")),
        )
    row["seconds"] = round(time.monotonic() - started, 4)
    row["finished_at"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return row


def run_request(problem: Problem | Scenario, settings: Mapping[str, Any]) -> PlanRequest:
    """The plan request of a run: its solver, mode, time limit and seed, with the sweep's
    ``exact_workers`` and ``samples`` where they apply (they are the sweep's settings for
    whichever runs use them, not demands of every run: robots with bodies under replan
    ``none`` run no solver, for one)."""
    options: dict[str, Any] = {}
    if "exact_workers" in settings:
        options["workers"] = settings["exact_workers"]
    if "samples" in settings:
        options["samples"] = settings["samples"]
    replan = settings["replan"] if isinstance(problem, Scenario) else None
    request = PlanRequest(problem, settings["solver"], replan, time_limit=settings["time_limit"], seed=settings["seed"], options=options)
    unused = option_conflicts(request)
    return replace(request, options={k: v for k, v in options.items() if k not in unused}) if unused else request


# -- 4. the sweep ----------------------------------------------------------------------------
def run_sweep(
    config: SweepConfig,
    store: ResultStore,
    *,
    engine: str = "local",
    workers: int | None = None,
    scheduler: str | None = None,
    retry_failed: bool = False,
    progress: Callable[[SweepProgress], None] | None = None,
    runs: Sequence[RunSpec] | None = None,
) -> SweepOutcome:
    """Run every run of ``config`` not yet in ``store``, storing each as it finishes.

    ``retry_failed`` runs again the runs stored as failed (a failed run is a result: an
    infeasible scenario stays infeasible, so by default it is not retried). ``runs``: the
    result of ``expand_runs(config)`` when the caller has it already (it validates the
    scenario files before opening the store).

    Raises
    ------
    SweepInterrupted
        On Ctrl-C, after storing every run that had finished (``stored`` says how many).
    EngineError
        The engine failed; ``SchedulerLost`` (the dask scheduler went away) says how many
        runs are stored.
    """
    if engine not in ENGINES:
        raise InputError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    runs = list(expand_runs(config) if runs is None else runs)
    keys = [r.key for r in runs]
    if len(set(keys)) != len(keys):  # expand_runs refuses this; guard the invariant
        raise InputError(f"{config.path}: two combinations give the same run")
    store.register_sweep(config.name, config.as_data(), keys)
    done_before = store.stored_keys(keys)
    if retry_failed:
        done_before -= store.failed_keys(keys)
    todo = [r for r in runs if r.key not in done_before]
    started = time.monotonic()
    counts = {"stored": 0, "elsewhere": 0, "failed": 0, "finished": 0}

    def report() -> None:
        if progress is not None:
            progress(SweepProgress(len(done_before) + counts["stored"] + counts["elsewhere"], len(runs), len(done_before),
                                   counts["failed"], time.monotonic() - started, counts["finished"]))

    def on_result(row: dict[str, Any]) -> None:
        counts["finished"] += 1
        if store.add_run(row):
            counts["stored"] += 1
            counts["failed"] += row["status"] == "failed"
        elif row["key"] not in done_before:  # stored meanwhile by another driver of the same sweep
            counts["elsewhere"] += 1
        report()

    report()
    try:
        if todo:
            ENGINES[engine](execute_run, todo, on_result, workers=workers, scheduler=scheduler)
    except KeyboardInterrupt:
        # Count what the store holds: Ctrl-C may land between a commit and our counter.
        raise SweepInterrupted(len(store.stored_keys(keys)), len(runs)) from None
    except SchedulerLost as lost:
        raise SchedulerLost(lost.address, stored=len(store.stored_keys(keys)), total=len(runs)) from None
    return SweepOutcome(len(runs), len(done_before), counts["stored"], counts["failed"], time.monotonic() - started,
                        counts["elsewhere"])


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep: what is stored stays stored; re-running resumes."""

    def __init__(self, stored: int, total: int) -> None:
        super().__init__(f"{stored} of {total} runs stored")
        self.stored, self.total = stored, total
