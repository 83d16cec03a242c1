"""VDA 5050 over MQTT: whole missions through the embedded broker, beside the same plans over TCP.

Writes bench/results/vda5050.md and vda5050.json. For each plan (the Figure 4 plan; a
20-robot workspace plan of robots with bodies, ``attnplan generate --robots 20 --operators 3
--size 30x30 --seed 3``, solved with ``--time-limit 30``; the shared-map planner shares its
time between stages and searches on parallel workers, so its plan varies between runs: 36.9,
46.0 and 50.4 s here; the table gives the planned makespan), in one run:

- VDA 5050: ``attnplan broker`` (a password file, the built-in ACL), ``attnplan controller --mqtt``, one ``attnplan robot --mqtt``
  process per robot (simulated AGVs, no faults): clean, and with 10% of the best-effort
  messages dropped by the broker and one AGV killed (SIGKILL) halfway and restarted from its
  state file;
- the baseline: the same plan over attnplan's own TCP protocol (``controller --listen``,
  ``robot --connect``), clean.

Per mission: the exit code, the realised makespan against the planned one, the checker's
verdict on the realised run, the broker's drops, wall time. REPEATS missions each at a tenth
of wall speed (a plan second is 0.1 wall seconds), and REAL missions at wall speed; medians.
At a tenth of wall speed every millisecond a message spends in the broker counts ten times
in plan time: the two speeds show what the messaging costs.

    python bench/vda5050.py [--repeats 3] [--real 1]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from attnplan.cli import main as attnplan
from attnplan.waypoints import route_for
from attnplan.execution.vda5050.security import hash_password
from attnplan.io import load_plan

from results_file import ROOT, header, median, number, percent, ratio, table, write


def start(*args: str, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "attnplan", *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=ROOT, env={**os.environ, **(env or {})})


def logins(folder: Path, names: list[str]) -> tuple[Path, dict[str, dict]]:
    """A password file for the broker (the production hash) and each user's environment
    (ATTNPLAN_MQTT_PASSWORD; --mqtt-username goes on the command line)."""
    passwd = folder / f"passwd-{len(names)}"
    passwd.write_text("".join(f"{name}:{hash_password(f'bench-{name}')}\n" for name in ["master", *names]))
    return passwd, {name: {"ATTNPLAN_MQTT_PASSWORD": f"bench-{name}"} for name in ["master", *names]}


def vda_mission(plan_path: Path, folder: Path, tag: str, *, time_scale: float, drop: float, kill: str | None) -> dict:
    plan = load_plan(plan_path)
    passwd, env = logins(folder, [r.name for r in plan.robots])
    procs: list[subprocess.Popen] = []
    try:
        broker = start("broker", "--listen", "127.0.0.1:0", "--password-file", str(passwd), "--drop", str(drop), "--seed", str(len(tag)))
        procs.append(broker)
        port = int(broker.stdout.readline().strip().rsplit(":", 1)[1])
        mqtt = ("--mqtt", f"127.0.0.1:{port}")
        started = time.monotonic()

        def robot(name: str) -> subprocess.Popen:
            return start("robot", name, *mqtt, "--mqtt-username", name, "--state-file", str(folder / f"{tag}-{name}.json"), "-q", "--retry-for", "120",
                         env=env[name])

        robots = {r.name: robot(r.name) for r in plan.robots}
        procs += robots.values()
        ctl = start("controller", str(plan_path), *mqtt, "--mqtt-username", "master", "--time-scale", str(time_scale), "-q", "--connect-timeout", "120",
                    env=env["master"])
        procs.append(ctl)
        if kill is not None:
            state = folder / f"{tag}-{kill}.json"
            halfway = route_for(next(r for r in plan.robots if r.name == kill)).last // 2
            while time.monotonic() - started < 300 and ctl.poll() is None and _progress(state) < halfway:
                time.sleep(0.02)
            robots[kill].send_signal(signal.SIGKILL)
            robots[kill].wait(timeout=10)
            time.sleep(0.5)
            robots[kill] = robot(kill)
            procs.append(robots[kill])
        text, _ = ctl.communicate(timeout=600)
        wall = time.monotonic() - started
        broker.send_signal(signal.SIGTERM)
        broker_text, _ = broker.communicate(timeout=30)
        dropped = re.search(r"dropped (\d+) of (\d+)", broker_text)
        return _row(text, plan, ctl.returncode, wall, transport="VDA 5050", drop=drop, kill=kill,
                    dropped=None if dropped is None else (int(dropped[1]), int(dropped[2])))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)


def _progress(state: Path) -> int:
    """Waypoints an AGV has passed in its first order (its state file), -1 before any."""
    try:
        return json.loads(state.read_text())["lastNodeSequenceId"] // 2
    except (OSError, ValueError, KeyError):
        return -1


def tcp_mission(plan_path: Path, folder: Path, tag: str, *, time_scale: float) -> dict:
    plan = load_plan(plan_path)
    env = {"ATTNPLAN_SECRET": "bench-secret"}
    procs: list[subprocess.Popen] = []
    try:
        ctl = start("controller", str(plan_path), "--listen", "127.0.0.1:0", "--time-scale", str(time_scale), "-q", "--connect-timeout", "120", env=env)
        procs.append(ctl)
        port = int(ctl.stdout.readline().split()[2].rstrip(";").rsplit(":", 1)[1])
        started = time.monotonic()
        procs += [start("robot", r.name, "--connect", f"127.0.0.1:{port}", "-q", "--retry-for", "120", env=env) for r in plan.robots]
        text, _ = ctl.communicate(timeout=600)
        return _row(text, plan, ctl.returncode, time.monotonic() - started, transport="TCP", drop=0.0, kill=None, dropped=None)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)


def _row(text: str, plan, code: int, wall: float, **fields) -> dict:
    summary = next((line for line in text.splitlines() if line.startswith("mission over")), "")
    realised = float(summary.split("t=")[1].split()[0]) if summary else None
    verdict = next((line for line in text.splitlines() if line.startswith("realised run")), None)
    violations = None if verdict is None else int(re.search(r": (\d+) violations", verdict)[1])
    collisions = None if verdict is None or "collisions" not in verdict else int(re.search(r"(\d+) collisions", verdict)[1])
    done = re.search(r"(\d+)/(\d+) robots at their goal", summary)
    return {"robots": len(plan.robots), "code": code, "at_goal": None if done is None else int(done[1]), "planned": plan.makespan,
            "realised": realised, "violations": violations, "collisions": collisions, "wall": wall, **fields}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="missions per case at a tenth of wall speed")
    parser.add_argument("--real", type=int, default=1, help="missions per case at wall speed")
    args = parser.parse_args()
    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        plans = {"Figure 4 (3 robots, lanes)": folder / "figure4.json", "workspace (20 robots with bodies, 30x30)": folder / "ws20.json"}
        assert attnplan(["solve", str(ROOT / "examples" / "figure4.yaml"), "-o", str(plans["Figure 4 (3 robots, lanes)"]), "-q"]) == 0
        assert attnplan(["generate", "--robots", "20", "--operators", "3", "--size", "30x30", "--seed", "3", "-o", str(folder / "ws20.yaml"), "-q"]) == 0
        assert attnplan(["solve", str(folder / "ws20.yaml"), "--time-limit", "30", "-o", str(plans["workspace (20 robots with bodies, 30x30)"]), "-q"]) == 0
        for scale, repeats in ((0.1, args.repeats), (1.0, args.real)):
            for name, path in plans.items():
                kill = load_plan(path).robots[1].name
                for k in range(repeats):  # in turns: the machine's noise hits all alike
                    for case, mission in (
                        ("TCP, clean", lambda tag: tcp_mission(path, folder, tag, time_scale=scale)),
                        ("VDA 5050, clean", lambda tag: vda_mission(path, folder, tag, time_scale=scale, drop=0.0, kill=None)),
                        ("VDA 5050, 10% dropped, one AGV killed and restarted",
                         lambda tag: vda_mission(path, folder, tag, time_scale=scale, drop=0.1, kill=kill)),
                    ):
                        row = {"plan": name, "case": case, "time_scale": scale, **mission(f"{len(rows)}")}
                        rows.append(row)
                        print(json.dumps(row), flush=True)
    lines = header(
        "VDA 5050 over MQTT: missions through the embedded broker",
        "Every process on 127.0.0.1: one broker, one controller, one process per robot. Medians of the missions of each case; "
        "the realised makespan in plan seconds; time scale: wall seconds per plan second.",
        libraries=("amqtt", "aiomqtt"),
    )
    table_rows = []
    for name, scale in dict.fromkeys((r["plan"], r["time_scale"]) for r in rows):
        for case in dict.fromkeys(r["case"] for r in rows):
            group = [r for r in rows if r["plan"] == name and r["case"] == case and r["time_scale"] == scale]
            if not group:
                continue
            realised = median(r["realised"] for r in group)
            planned = group[0]["planned"]
            drops = [r["dropped"] for r in group if r.get("dropped")]
            lost, sent = sum(d[0] for d in drops), sum(d[1] for d in drops)
            dropped = f"{lost} of {sent} ({percent(lost / max(1, sent))})" if drops else "-"
            tcp = group[0]["transport"] == "TCP"
            table_rows.append((
                name, f"{scale:g}", case, len(group), sum(r["code"] == 0 for r in group),
                f"{median(r['at_goal'] for r in group):g}/{group[0]['robots']}", number(planned, 2), number(realised, 2),
                number(ratio(realised, planned), 3), "-" if tcp else sum(r["violations"] or 0 for r in group),
                "-" if tcp or group[0]["collisions"] is None else sum(r["collisions"] or 0 for r in group), dropped,
                number(median(r["wall"] for r in group), 1),
            ))
    lines += [""] + table(
        ["plan", "time scale", "case", "missions", "exit 0", "at goal (median)", "planned", "realised (median)", "realised / planned",
         "violations", "collisions", "dropped", "wall s"],
        table_rows, align="lrlrrrrrrrrrr",
    )
    lines += [
        "",
        "Violations and collisions: the independent checker on the realised run as the AGVs reported it (at most p robots "
        "supervised, every stay supervised; robots with bodies at least 2r apart). The TCP controller checks no realised run; "
        "its missions are the baseline of the realised makespan: the same controller, stepping waypoint by waypoint, where "
        "VDA 5050 releases each base up to the next decision. The broker drops only best-effort (QoS 0) messages. "
        "Each stop at a decision point (a segment's entry, a precedence of robots sharing a map) costs a round trip "
        "through the broker (the AGV's state to the master, the order update back) where TCP has one hop each way.",
    ]
    write("vda5050", lines, data=rows)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
