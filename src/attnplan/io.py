"""Problem and plan files <-> model: the only file-format code (maps live in workspace/).

Everything read from a file is validated here, once, with errors that name the file, the
robot and the field; the rest of the package trusts the model objects it gets.
"""

from __future__ import annotations

import json
import math
import os
import re
import unicodedata
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from .errors import InputError
from .files import read_bytes, write_atomic  # noqa: F401 - write_atomic is io's public API too
from .model import DEFAULT_ROBOT_RADIUS, MAX_CELLS, MAX_MAGNITUDE, MIN_MAGNITUDE, PLAN_STATUSES, Attention, Check, Distribution, Margin, Need, Operator, Plan, Policy, Problem, Robot, Robustness, RouteRequest, SavedTree, Scenario, Segment, merge_segments
from .noise import DriveNoise
# Grids, maps and scenario files import numpy: loaded when a workspace is read, so that
# `attnplan check` of a plain problem starts without it (issue 11: well under 0.3 s).
if TYPE_CHECKING:
    from .workspace.grid import Grid, Zone

PLAN_FORMAT = "attnplan.plan/1"
PLAN_FORMAT_2 = "attnplan.plan/2"  # breakpoints carry speeds: velocity-continuous motion

# A stay must also be visible at the scale of the whole mission: at least this fraction of
# a bound on every solver's makespan (the longest travel time plus all stays and switch
# times in a row). The checker resolves 1e-9 of the times it compares; 1e-8 leaves a factor
# 10. (5000-long lanes with a 0.004 segment: 0.004 >= 1e-8 * 5000.008.)
MIN_STAY_FRACTION = 1e-8
# More operators than stays change nothing; a million is far beyond any real mission and
# keeps every per-operator structure small.
MAX_OPERATORS = 1_000_000
MAX_AGENTS = 100_000  # rows taken from a scenario file
# Plan files repeat the problem and add times: at most a million robots' horizon each.
MAX_PLAN_TIME = 1e15
# Nesting deeper than this is refused while parsing (a plan file is about 10 levels deep).
MAX_DEPTH = 100

# A margin of more than ten times a stay on each side is surely a typo (10 for 10%).
MAX_MARGIN_FRACTION = 10.0

PROBLEM_KEYS = {"operators", "switch_time", "robots", "workspace"}
ROBOT_KEYS = {"name", "length", "speed", "critical", "checks", "acceleration", "deceleration", "type"}
ROUTE_KEYS = {"name", "start", "goal", "speed", "acceleration", "deceleration", "type"}
OPERATOR_KEYS = {"name", "skills", "available"}
SEGMENT_KEYS = {"segment", "span", "supervision", "skill", "operators"}
WORKSPACE_KEYS = {"width", "height", "connectivity", "obstacles", "dangerous", "map", "terrain", "robot_radius", "collisions", "scen", "agents"}
ZONE_KEYS = {"rect", "skill", "operators", "supervision"}  # a dangerous rectangle with properties
TERRAIN_KEYS = ZONE_KEYS - {"rect"}  # the properties of a map's own dangerous cells
PLAN_KEYS = {
    "format", "operators", "switch_time", "makespan", "lower_bound", "status", "solver",
    "stats", "robots", "attention", "robot_radius", "margin",
}
MARGIN_KEYS = {"seconds", "fraction"}
PLAN_ROBOT_KEYS = ROBOT_KEYS | {"policy", "path", "starts_inside"}
ATTENTION_KEYS = {"operator", "robot", "start", "end"}


class _UniqueKeyLoader(yaml.SafeLoader):
    """A safe YAML loader that rejects duplicate and non-scalar keys and supports merge keys.

    ``<<: *anchor`` merges the anchored mapping's keys in, and keys written beside it
    override them (YAML 1.1 merge); two keys written in the same mapping are an error.
    """

    def compose_node(self, parent, index):  # noqa: ANN001 - PyYAML's signature
        # PyYAML composes recursively; bound the depth here so that deep nesting is one
        # clear error instead of a RecursionError deep inside the parser.
        self._depth = getattr(self, "_depth", 0) + 1
        try:
            if self._depth > MAX_DEPTH:
                mark = self.peek_event().start_mark
                raise yaml.composer.ComposerError(None, None, f"nested more than {MAX_DEPTH} levels deep", mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


_MERGE_TAG = "tag:yaml.org,2002:merge"


def _construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode, deep: bool = False):
    seen: set[Any] = set()
    for key_node, _ in node.value:
        mark = key_node.start_mark
        if key_node.tag == _MERGE_TAG:
            continue
        if not isinstance(key_node, yaml.ScalarNode):
            what = "list" if isinstance(key_node, yaml.SequenceNode) else "mapping"
            raise yaml.constructor.ConstructorError(
                None, None, f"a key must be a name, not a {what}", mark
            )
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", mark
            )
        seen.add(key)
    # SafeLoader's construct_mapping flattens merge keys first, so explicit keys win.
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
# PyYAML follows YAML 1.1, where 1e9 and 2.5e3 (no sign in the exponent) are text; YAML 1.2
# and JSON read them as numbers, and so do people. (Only this loader changes, not PyYAML's.)
_UniqueKeyLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^(?:[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?|[-+]?\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object whose keys are all different (as in YAML files: the last must not win)."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {key!r}")
        out[key] = value
    return out


def read_document(path: str | os.PathLike[str]) -> Any:
    """Read a YAML or JSON file (JSON when the name ends in ``.json``) into Python data."""
    path = Path(path)
    raw = read_bytes(path)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    if not text.strip():
        raise InputError(f"{path}: file is empty")
    if path.suffix.lower() == ".json":
        try:
            return json.loads(text, parse_constant=_reject_constant, object_pairs_hook=_unique_keys)
        except RecursionError:
            raise InputError(f"{path}: invalid JSON: nested too deeply") from None
        except (json.JSONDecodeError, ValueError) as exc:
            detail = exc.msg if isinstance(exc, json.JSONDecodeError) else str(exc)
            where = f" (line {exc.lineno}, column {exc.colno})" if isinstance(exc, json.JSONDecodeError) else ""
            raise InputError(f"{path}: invalid JSON: {detail.split(';')[0]}{where}") from None
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except RecursionError:  # the composer is bounded; this guards the constructor
        raise InputError(f"{path}: invalid YAML: nested more than {MAX_DEPTH} levels deep") from None
    except ValueError as exc:  # a whole number beyond Python's 4,300 digits, as in JSON
        raise InputError(f"{path}: invalid YAML: {str(exc).split(';')[0]}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        raise InputError(f"{path}: invalid YAML: {problem}{where}") from None


class _Fields:
    """Type and range checks that raise an InputError naming the file and the field."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, where: str, message: str) -> InputError:
        return InputError(f"{self.path}: {where}: {message}" if where else f"{self.path}: {message}")

    def mapping(self, value: Any, where: str, allowed: set[str], required: set[str]) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.fail(where, f"must be a mapping of keys to values, not {kind_of(value)}")
        for key in value:
            if not isinstance(key, str) or key not in allowed:
                hint = _closest(str(key), allowed)
                raise self.fail(where, f"unknown key {key!r}" + (f" (did you mean {hint!r}?)" if hint else ""))
        for key in sorted(required - set(value)):
            raise self.fail(where, f"missing key {key!r}")
        return value

    def number(self, value: Any, where: str, *, minimum: float | None = None, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(where, f"must be a number, not {kind_of(value)}")
        try:
            number = float(value)
        except OverflowError:  # a whole number of hundreds of digits
            raise self.fail(where, f"must be a finite number, not {_show_int(value)}") from None
        if not math.isfinite(number):
            raise self.fail(where, f"must be a finite number, not {value}")
        if positive and number <= 0:
            raise self.fail(where, f"must be > 0, not {_show(number)}")
        if minimum is not None and number < minimum:
            raise self.fail(where, f"must be >= {_show(minimum)}, not {_show(number)}")
        return number

    def plan_number(self, value: Any, where: str) -> float:
        """A time or arc length in a plan: finite, and small enough that differences stay finite."""
        number = self.number(value, where)
        if abs(number) > MAX_PLAN_TIME:
            raise self.fail(where, f"{_show(number)} is outside the supported range of plan times: -{_show(MAX_PLAN_TIME)} to {_show(MAX_PLAN_TIME)}")
        return number

    def magnitude(self, value: Any, where: str, *, zero: str | None) -> float:
        """A number in [MIN_MAGNITUDE, MAX_MAGNITUDE], or 0 unless ``zero`` is None (a text
        saying what 0 means, for the message, or "")."""
        number = self.number(value, where, positive=zero is None)
        if number < 0:
            wanted = f"> 0 (or 0 for {zero})" if zero else ">= 0"
            raise self.fail(where, f"must be {wanted}, not {_show(number)}")
        if number == 0.0:
            return number
        if not MIN_MAGNITUDE <= number <= MAX_MAGNITUDE:
            allowed = "" if zero is None else "0 or "
            raise self.fail(
                where, f"{_show(number)} is outside the supported range: {allowed}{_show(MIN_MAGNITUDE)} to {_show(MAX_MAGNITUDE)}"
            )
        return number

    def integer(self, value: Any, where: str, *, minimum: int, maximum: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise self.fail(where, f"must be a whole number, not {kind_of(value)}")
        if value < minimum:
            raise self.fail(where, f"must be >= {minimum}, not {_show_int(value)}")
        if maximum is not None and value > maximum:
            raise self.fail(where, f"must be at most {maximum:,}, not {_show_int(value)}")
        return value

    def string(self, value: Any, where: str) -> str:
        if not isinstance(value, str) or not value.strip():
            raise self.fail(where, f"must be a non-empty string, not {kind_of(value)}")
        bad = next((c for c in value if unicodedata.category(c) in _CONTROL), None)
        if bad is not None:
            # A newline would split the one-line messages (and logs) that print names.
            raise self.fail(where, f"{value!r} contains the control character {ascii(bad)}")
        return value

    def boolean(self, value: Any, where: str) -> bool:
        if not isinstance(value, bool):
            raise self.fail(where, f"must be true or false, not {kind_of(value)}")
        return value

    def sequence(self, value: Any, where: str) -> list[Any]:
        if not isinstance(value, list):
            raise self.fail(where, f"must be a list, not {kind_of(value)}")
        return value


def kind_of(value: Any) -> str:
    """How an error message names a value a user wrote: "the number 3", "a list", ..."""
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, str):
        return f"the text {value!r}" if len(value) < 40 else "a text"
    if isinstance(value, (int, float)):
        return f"the number {value}"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, Mapping):
        return "a mapping"
    return type(value).__name__


def _show(number: float) -> str:
    return f"{number:g}"


def _show_int(number: int) -> str:
    """A whole number as written, or by its size when it is very long (10**41)."""
    if abs(number) < 10**15:
        return str(number)
    digits = len(str(abs(number)))
    return f"{'-' if number < 0 else ''}{str(abs(number))[0]}e+{digits - 1} (a number of {digits} digits)" if digits > 300 else f"{float(number):.3g}"


# Unicode categories refused in names: controls (newline, tab, escape), format characters
# (bidirectional overrides that reorder a message) and line/paragraph separators.
_CONTROL = {"Cc", "Cf", "Cs", "Co", "Zl", "Zp"}


def _closest(key: str, allowed: set[str]) -> str | None:
    import difflib

    matches = difflib.get_close_matches(key, sorted(allowed), n=1, cutoff=0.6)
    return matches[0] if matches else None


def _robot_label(index: int, raw: Any) -> str:
    name = raw.get("name") if isinstance(raw, Mapping) else None
    clean = isinstance(name, str) and not any(unicodedata.category(c) in _CONTROL for c in name)
    return f"robots[{index}] ({name})" if clean else f"robots[{index}]"


def _parse_robot(fields: _Fields, raw: Any, where: str, allowed: set[str]) -> Robot:
    robot = fields.mapping(raw, where, allowed, {"name", "length"})
    name = fields.string(robot["name"], f"{where}: name")
    length = fields.magnitude(robot["length"], f"{where}: length", zero="a robot that does not move")
    speed = fields.magnitude(robot.get("speed", 1.0), f"{where}: speed", zero=None)
    if length > 0:
        fields.magnitude(length / speed, f"{where}: length / speed (its travel time)", zero=None)
    segments, checks, needs = [], [], []
    for k, segment in enumerate(fields.sequence(robot.get("critical", []), f"{where}: critical")):
        at = f"{where}: critical[{k}]"
        supervision, need = None, Need()
        if isinstance(segment, Mapping):  # {segment (or span): [s, f], supervision: {...}, skill: x, operators: n}
            entry = fields.mapping(segment, at, SEGMENT_KEYS, set())
            if ("segment" in entry) == ("span" in entry):
                raise fields.fail(at, "give the stretch as 'span: [start, finish]' (or 'segment'), once")
            key = "segment" if "segment" in entry else "span"
            segment = entry[key]
            if "supervision" in entry:
                supervision = parse_distribution(entry["supervision"], f"{at}: supervision", fields)
            need = Need(
                fields.string(entry["skill"], f"{at}: skill") if "skill" in entry else None,
                fields.integer(entry.get("operators", 1), f"{at}: operators", minimum=1, maximum=MAX_OPERATORS),
            )
            at = f"{at}: {key}"
        if not isinstance(segment, list) or len(segment) != 2:
            raise fields.fail(at, f"must be a pair [start, finish] (or {{span: [start, finish], skill: ..., operators: n}}), not {kind_of(segment)}")
        start = fields.number(segment[0], f"{at}: start")
        finish = fields.number(segment[1], f"{at}: finish")
        if not 0 <= start < finish <= length:
            raise fields.fail(
                at, f"segment [{_show(start)}, {_show(finish)}] must satisfy 0 <= start < finish <= length ({_show(length)})"
            )
        if (finish - start) / speed < MIN_MAGNITUDE:
            raise fields.fail(
                at, f"segment [{_show(start)}, {_show(finish)}] takes {_show((finish - start) / speed)} s at speed {_show(speed)}; "
                f"stays shorter than {_show(MIN_MAGNITUDE)} s are outside the supported range"
            )
        segments.append((start, finish))
        needs.append(need)
        if supervision is not None:
            if finish >= length:
                raise fields.fail(at, "a segment with supervision time must end before the goal: the robot stands at its end for the check")
            checks.append(Check(finish, supervision))
    for k, raw_check in enumerate(fields.sequence(robot.get("checks", []), f"{where}: checks")):  # plan files' form
        at = f"{where}: checks[{k}]"
        entry = fields.mapping(raw_check, at, {"at", "extra", "dist", "mean", "sd"}, {"at"})
        position = fields.number(entry["at"], f"{at}: at")
        if not 0 < position < length:
            raise fields.fail(f"{at}: at", f"must be inside the trajectory (0, {_show(length)}), not {_show(position)}")
        checks.append(Check(position, parse_distribution({k: v for k, v in entry.items() if k != "at"}, at, fields)))
    critical, merged_needs = _merge_with_needs(fields, where, segments, needs)
    for check in checks:
        if not any(s < check.position <= f for s, f in critical):
            raise fields.fail(f"{where}: checks", f"a check at {_show(check.position)} is not at the end of a critical segment")
    acceleration, deceleration = _parse_limits(fields, robot, where)
    return Robot(
        name=name, length=length, speed=speed, critical=critical, checks=tuple(sorted(checks, key=lambda c: c.position)),
        acceleration=acceleration, deceleration=deceleration,
        type=fields.string(robot["type"], f"{where}: type") if "type" in robot else None,
        needs=merged_needs,
    )


def _merge_with_needs(fields: _Fields, where: str, segments: list[Segment], needs: list[Need]) -> tuple[tuple[Segment, ...], tuple[Need, ...]]:
    """Merge touching or overlapping segments of one need; those of different needs may not meet."""
    if all(n == Need() for n in needs):
        return merge_segments(segments), ()
    order = sorted(range(len(segments)), key=lambda k: segments[k])
    merged: list[list[Any]] = []
    for k in order:
        (s, f), need = segments[k], needs[k]
        if merged and s <= merged[-1][1]:
            if merged[-1][2] != need:
                raise fields.fail(
                    f"{where}: critical[{k}]",
                    f"segment [{_show(s)}, {_show(f)}] meets [{_show(merged[-1][0])}, {_show(merged[-1][1])}], which asks for other operators; "
                    "segments with different skills or counts must not touch",
                )
            merged[-1][1] = max(merged[-1][1], f)
        else:
            merged.append([s, f, need])
    return tuple((s, f) for s, f, _ in merged), tuple(n for _, _, n in merged)


def _parse_operators(fields: _Fields, raw: Any) -> tuple[int, tuple[Operator, ...]]:
    """``operators: 3`` (identical, always on) or a list of named operators with skills and shifts."""
    if not isinstance(raw, list):
        return fields.integer(raw, "operators", minimum=0, maximum=MAX_OPERATORS), ()
    if len(raw) > MAX_OPERATORS:
        raise fields.fail("operators", f"must list at most {MAX_OPERATORS:,} operators, not {len(raw):,}")
    team, seen = [], {}
    for i, item in enumerate(raw):
        entry = fields.mapping(item, f"operators[{i}]", OPERATOR_KEYS, {"name"})
        name = fields.string(entry["name"], f"operators[{i}]: name")
        if name in seen:
            raise fields.fail(f"operators[{i}]: name", f"{name!r} is also the name of operators[{seen[name]}]")
        seen[name] = i
        where = f"operators[{i}] ({name})"
        skills = frozenset(fields.string(x, f"{where}: skills[{k}]") for k, x in enumerate(fields.sequence(entry.get("skills", []), f"{where}: skills")))
        available = None
        if "available" in entry:
            windows = []
            for k, window in enumerate(fields.sequence(entry["available"], f"{where}: available")):
                at = f"{where}: available[{k}]"
                if not isinstance(window, list) or len(window) != 2:
                    raise fields.fail(at, f"must be a pair [from, until] (seconds of mission time), not {kind_of(window)}")
                a, b = fields.number(window[0], f"{at}: from", minimum=0.0), fields.plan_number(window[1], f"{at}: until")
                if not a < b:
                    raise fields.fail(at, f"[{_show(a)}, {_show(b)}] must end after it starts")
                windows.append((a, b))
            if not windows:
                raise fields.fail(f"{where}: available", "must list at least one shift [from, until] (leave it out for an operator always on)")
            available = merge_segments(windows)  # overlapping shifts of one person are one shift
        team.append(Operator(name, skills, available))
    return len(team), tuple(team)


def _operator_data(operator: Operator) -> dict[str, Any]:
    data: dict[str, Any] = {"name": operator.name, "skills": sorted(operator.skills)}
    if operator.available is not None:
        data["available"] = [[a, b] for a, b in operator.available]
    return data


def _check_needs(fields: _Fields, robots: Sequence[Robot | RouteRequest], operators: int, team: tuple[Operator, ...]) -> None:
    """Every critical segment can be watched by operators that exist: the skills, the count,
    and (for a stay of its full-speed duration) a moment at which enough of them are on shift."""
    for i, robot in enumerate(robots):
        where = f"robots[{i}] ({robot.name})"
        if isinstance(robot, RouteRequest):  # its segments come with its route (workspace/routing.py checks them)
            if robot.type is not None and not team:
                raise fields.fail(f"{where}: type", f"asks for the skill {robot.type!r}, but the {operators} operators are identical: list them by name with their skills")
            if robot.type is not None and not any(robot.type in o.skills for o in team):
                raise fields.fail(f"{where}: type", f"no operator has the skill {robot.type!r} to watch this {robot.type} robot")
            continue
        for k, (s, f) in enumerate(robot.critical):
            at, need, skills = f"{where}: critical segment [{_show(s)}, {_show(f)}]", robot.need(k), robot.skills_for(k)
            named = ", ".join(sorted(skills))
            if not team:
                if skills:
                    raise fields.fail(at, f"asks for skill(s) {named}, but the {operators} operators are identical: list them by name with their skills")
                if operators and need.operators > operators:  # no operators at all: infeasible when solving (exit 3)
                    raise fields.fail(at, f"asks for {need.operators} operators, but there are only {operators}")
                continue
            able = [o for o in team if o.can_watch(skills)]
            if not able:
                raise fields.fail(at, f"asks for skill(s) {named}; no operator has them all")
            if need.operators > len(able):
                who = ", ".join(o.name for o in able)
                raise fields.fail(at, f"asks for {need.operators} operators" + (f" with skill(s) {named}" if skills else "") + f", but only {len(able)} can watch it ({who})")
            stay = (f - s) / robot.speed + robot.check_time((s, f))
            earliest = s / robot.speed
            if not _fits_shifts(able, need.operators, earliest, stay):
                raise fields.fail(
                    at, f"needs {need.operators} operator(s)" + (f" with skill(s) {named}" if skills else "")
                    + f" on shift together for {_show(stay)} s after t={_show(earliest)}, and their shifts never allow it",
                )


def _fits_shifts(able: list[Operator], count: int, earliest: float, stay: float) -> bool:
    """Whether ``count`` of these operators are all on shift for some [t, t + stay], t >= earliest.

    Some such t is a window's start (or ``earliest``): slide any fitting interval left until
    it meets one."""
    windows = [o.available if o.available is not None else ((0.0, math.inf),) for o in able]
    candidates = {earliest, *(a for w in windows for a, _ in w if a >= earliest)}
    for t in candidates:
        if sum(any(a <= t and t + stay <= b for a, b in w) for w in windows) >= count:
            return True
    return False


def parse_distribution(raw: Any, where: str, fields: _Fields | None = None) -> Distribution:
    """A :class:`~attnplan.model.Distribution` of seconds, the one reader of both syntaxes.

    With ``fields`` (a problem or plan file's): a mapping ``{extra: [lo, hi]}`` (uniform) or
    ``{dist: lognormal, mean: m, sd: s}``, each number within the supported magnitudes.
    Without (a flag, which ``where`` names): a text, ``2`` (a constant), ``uniform:LO,HI``
    (0 <= LO <= HI) or ``lognormal:MEDIAN,SIGMA`` (median > 0).

    Raises
    ------
    InputError
        Naming the file and field, or the flag, and the syntax wanted.

    Examples
    --------
    >>> parse_distribution("uniform:0.5,1.5", "--confirm-delay")
    Distribution(dist='uniform', low=0.5, high=1.5, mean=0.0, sd=0.0)
    >>> parse_distribution("2", "--confirm-delay").reserve
    2.0
    """
    if fields is None:
        return _distribution_of_text(raw, where)
    entry = fields.mapping(raw, where, {"extra", "dist", "mean", "sd"}, set())
    if "extra" in entry:
        if set(entry) != {"extra"}:
            raise fields.fail(where, "give either extra: [lo, hi] or dist: lognormal with mean and sd, not both")
        pair = entry["extra"]
        if not isinstance(pair, list) or len(pair) != 2:
            raise fields.fail(f"{where}: extra", f"must be a pair [lo, hi] of seconds, not {kind_of(pair)}")
        low = fields.magnitude(pair[0], f"{where}: extra[0]", zero="no minimum")
        high = fields.magnitude(pair[1], f"{where}: extra[1]", zero=None)
        if low > high:
            raise fields.fail(f"{where}: extra", f"lo {_show(low)} is above hi {_show(high)}")
        return Distribution("uniform", low=low, high=high)
    if entry.get("dist") != "lognormal" or set(entry) != {"dist", "mean", "sd"}:
        raise fields.fail(where, "must be {extra: [lo, hi]} or {dist: lognormal, mean: m, sd: s}")
    mean = fields.magnitude(entry["mean"], f"{where}: mean", zero=None)
    sd = fields.magnitude(entry["sd"], f"{where}: sd", zero="a fixed time")
    distribution = Distribution("lognormal", mean=mean, sd=sd)
    fields.magnitude(distribution.reserve, f"{where}: its 95% quantile", zero=None)
    return distribution


def _distribution_of_text(text: Any, where: str) -> Distribution:
    """A flag's distribution: ``2``, ``uniform:LO,HI`` or ``lognormal:MEDIAN,SIGMA``."""
    usage = InputError(f"{where} {text!r}: give seconds (2), lognormal:MEDIAN,SIGMA (median > 0) or uniform:LO,HI (0 <= LO <= HI)")
    if not isinstance(text, str):
        raise usage
    kind, _, rest = text.partition(":")
    try:
        values = [float(kind)] * 2 if not rest else [float(x) for x in rest.split(",")]
    except ValueError:
        raise usage from None
    kind = "constant" if not rest else kind
    if kind not in ("constant", "lognormal", "uniform") or len(values) != 2 or not all(math.isfinite(v) and v >= 0 for v in values):
        raise usage
    if (kind == "lognormal" and values[0] <= 0) or (kind == "uniform" and values[1] < values[0]):
        raise usage
    if kind == "constant":
        return Distribution("constant", low=values[0], high=values[0])
    if kind == "uniform":
        return Distribution("uniform", low=values[0], high=values[1])
    try:
        distribution = Distribution.lognormal(*values)
    except OverflowError:
        raise usage from None
    if not (math.isfinite(distribution.mean) and math.isfinite(distribution.sd)):
        raise usage
    return distribution


def _unique_names(fields: _Fields, robots: list[Robot]) -> None:
    seen: dict[str, int] = {}
    for index, robot in enumerate(robots):
        if robot.name in seen:
            raise fields.fail(f"robots[{index}] ({robot.name})", f"duplicate name (also robots[{seen[robot.name]}])")
        seen[robot.name] = index


@dataclass(frozen=True)
class _Workspace:
    grid: Grid
    robot_radius: float
    collisions: bool
    scen_robots: tuple[RouteRequest, ...] | None  # the first K agents of workspace.scen


def _parse_workspace(fields: _Fields, raw: Any, folder: Path, operators: int, team: tuple[Operator, ...]) -> _Workspace:
    from .workspace.scen import parse_scen, scen_agents

    where = "workspace"
    spec = fields.mapping(raw, where, WORKSPACE_KEYS, set())
    grid = _parse_grid(fields, spec, folder, operators, team)
    radius = DEFAULT_ROBOT_RADIUS
    if "robot_radius" in spec:
        radius = fields.number(spec["robot_radius"], f"{where}: robot_radius", positive=True)
        if radius > 0.5:
            # Wider discs would overlap in neighbouring cells, where robots must stand.
            raise fields.fail(f"{where}: robot_radius", f"must be at most 0.5 (half a cell), not {_show(radius)}")
    # Robots that share a map have bodies unless the file says otherwise (issue 12);
    # `collisions: false` is the paper's assumption, robots that may drive through each other.
    collisions = fields.boolean(spec.get("collisions", True), f"{where}: collisions")
    if collisions and radius > DEFAULT_ROBOT_RADIUS * (1 + 1e-12):
        # The plan graph keeps discs apart up to the radius at which a robot moving diagonally
        # past one in the neighbouring cell just touches it; wider ones would need the corner
        # cells of every diagonal move too, which the planners do not reserve.
        raise fields.fail(
            f"{where}: robot_radius",
            f"robots kept apart (collisions: true) are planned up to {DEFAULT_ROBOT_RADIUS:.6g} (sqrt(2)/4 of a cell), not {_show(radius)}",
        )
    scen_robots = None
    if "scen" in spec or "agents" in spec:
        if "scen" not in spec or "agents" not in spec:
            raise fields.fail(where, "'scen' and 'agents' go together: the first AGENTS rows of the scenario file")
        scen_path = Path(fields.string(spec["scen"], f"{where}: scen"))
        scen_path = scen_path if scen_path.is_absolute() else folder / scen_path
        agents = fields.integer(spec["agents"], f"{where}: agents", minimum=1, maximum=MAX_AGENTS)
        text = read_bytes(scen_path, "scenario file").decode("utf-8", "replace")
        pairs = scen_agents(parse_scen(text, str(scen_path)), agents, grid, str(scen_path))
        scen_robots = tuple(RouteRequest(f"a{k + 1}", start, goal) for k, (start, goal) in enumerate(pairs))
    return _Workspace(grid, radius, collisions, scen_robots)


def _parse_grid(fields: _Fields, spec: Mapping[str, Any], folder: Path, operators: int, team: tuple[Operator, ...]) -> Grid:
    from .workspace.grid import ZoneConflict, empty_grid, with_rectangles
    from .workspace.movingai import load_map

    where = "workspace"
    connectivity = fields.integer(spec.get("connectivity", 8), f"{where}: connectivity", minimum=4)
    if connectivity not in (4, 8):
        raise fields.fail(f"{where}: connectivity", f"must be 4 or 8, not {connectivity}")
    if "map" in spec:
        if "width" in spec or "height" in spec:
            raise fields.fail(where, "give either 'map' or 'width' and 'height', not both")
        map_path = Path(fields.string(spec["map"], f"{where}: map"))
        grid = load_map(map_path if map_path.is_absolute() else folder / map_path, connectivity)
    else:
        for key in ("width", "height"):
            if key not in spec:
                raise fields.fail(where, f"missing key {key!r} (or give a 'map')")
        width = fields.integer(spec["width"], f"{where}: width", minimum=1)
        height = fields.integer(spec["height"], f"{where}: height", minimum=1)
        if width * height > MAX_CELLS:
            raise fields.fail(where, f"{width} x {height} cells is too large (at most {MAX_CELLS:,})")
        grid = empty_grid(width, height, connectivity)
    terrain = None
    if "terrain" in spec:
        if "map" not in spec:
            raise fields.fail(f"{where}: terrain", "is what a map's own dangerous cells (S, W) ask for: it needs a 'map' (give rectangles their properties in 'dangerous')")
        if not grid.dangerous.any():
            raise fields.fail(f"{where}: terrain", "the map has no dangerous cells (S or W) to give it to")
        terrain = _parse_zone(fields, spec["terrain"], f"{where}: terrain", TERRAIN_KEYS, operators, team)
    rectangles: dict[str, list[tuple[int, int, int, int]]] = {}
    zones = []
    for key in ("obstacles", "dangerous"):
        boxes = []
        for k, box in enumerate(fields.sequence(spec.get(key, []), f"{where}: {key}")):
            at = f"{where}: {key}[{k}]"
            if key == "dangerous" and isinstance(box, Mapping):  # {rect: [x0, y0, x1, y1], skill: ..., operators: k, supervision: ...}
                zones.append(_parse_zone(fields, box, at, ZONE_KEYS, operators, team))
                box, at = box["rect"], f"{at}: rect"
            elif key == "dangerous":
                zones.append(None)
            if not isinstance(box, list) or len(box) != 4:
                form = " (or {rect: [x0, y0, x1, y1], skill: ..., operators: k, supervision: ...})" if key == "dangerous" and not at.endswith("rect") else ""
                raise fields.fail(at, f"must be [x0, y0, x1, y1]{form}, not {kind_of(box)}")
            x0, y0, x1, y1 = (fields.integer(v, at, minimum=0) for v in box)
            if not (x0 <= x1 < grid.width and y0 <= y1 < grid.height):
                raise fields.fail(at, f"rectangle {box} must satisfy 0 <= x0 <= x1 < {grid.width} and 0 <= y0 <= y1 < {grid.height}")
            boxes.append((x0, y0, x1, y1))
        rectangles[key] = boxes
    try:
        return with_rectangles(grid, rectangles["obstacles"], rectangles["dangerous"], zones=zones, terrain=terrain)
    except ZoneConflict as conflict:
        raise fields.fail(f"{where}: dangerous[{conflict.first}]", conflict.reason) from None


def _parse_zone(fields: _Fields, raw: Any, where: str, allowed: set[str], operators: int, team: tuple[Operator, ...]) -> Zone:
    """A dangerous rectangle's (or a map terrain's) properties, as a lane segment gives them:
    ``skill``, ``operators`` (a count) and ``supervision`` (a check when the robot leaves)."""
    from .workspace.grid import Zone

    entry = fields.mapping(raw, where, allowed, allowed & {"rect"})
    skill = fields.string(entry["skill"], f"{where}: skill") if "skill" in entry else None
    count = fields.integer(entry.get("operators", 1), f"{where}: operators", minimum=1, maximum=MAX_OPERATORS)
    supervision = parse_distribution(entry["supervision"], f"{where}: supervision", fields) if "supervision" in entry else None
    if not team:
        if skill is not None:
            raise fields.fail(f"{where}: skill", f"asks for the skill {skill!r}, but the {operators} operators are identical: list them by name with their skills")
        if operators and count > operators:  # no operators at all: infeasible when solving (exit 3), as on lanes
            raise fields.fail(f"{where}: operators", f"asks for {count} operators, but there are only {operators}")
    else:
        able = [o for o in team if skill is None or skill in o.skills]
        if not able:
            raise fields.fail(f"{where}: skill", f"asks for the skill {skill!r}; no operator has it")
        if count > len(able):
            who = ", ".join(o.name for o in able)
            with_skill = f" with the skill {skill!r}" if skill is not None else ""
            raise fields.fail(f"{where}: operators", f"asks for {count} operators{with_skill}, but only {len(able)} can watch it ({who})")
    return Zone(skill, count, supervision)


def _parse_cell(fields: _Fields, raw: Any, where: str, grid: Grid) -> tuple[int, int]:
    if not isinstance(raw, list) or len(raw) != 2:
        raise fields.fail(where, f"must be a cell [x, y], not {kind_of(raw)}")
    x, y = (fields.integer(v, where, minimum=0) for v in raw)
    if not grid.inside((x, y)):
        raise fields.fail(where, f"cell [{x}, {y}] is outside the {grid.width} x {grid.height} grid")
    if grid.is_blocked((x, y)):
        raise fields.fail(where, f"cell [{x}, {y}] is blocked")
    return x, y


def _parse_request(fields: _Fields, raw: Any, where: str, grid: Grid | None) -> RouteRequest:
    robot = fields.mapping(raw, where, ROUTE_KEYS, {"name", "start", "goal"})
    if grid is None:
        raise fields.fail(where, "has 'start' and 'goal', which need a 'workspace'")
    speed = fields.magnitude(robot.get("speed", 1.0), f"{where}: speed", zero=None)
    # Every route of this grid must be in the supported range: its shortest stay (half a
    # cell) at least MIN_MAGNITUDE, its longest route (every cell, diagonally) at most
    # MAX_MAGNITUDE. Routes are found later, by several planners; this holds for them all.
    fastest = 0.5 / MIN_MAGNITUDE
    slowest = max(grid.width * grid.height - 1, 1) * math.sqrt(2.0) / MAX_MAGNITUDE
    if not slowest <= speed <= fastest:
        raise fields.fail(
            f"{where}: speed", f"{_show(speed)} is outside the supported range on this {grid.width} x {grid.height} grid: "
            f"{_show(slowest)} to {_show(fastest)} (half a cell must take at least {_show(MIN_MAGNITUDE)} s, "
            f"a route through every cell at most {_show(MAX_MAGNITUDE)} s)"
        )
    acceleration, deceleration = _parse_limits(fields, robot, where)
    return RouteRequest(
        name=fields.string(robot["name"], f"{where}: name"),
        start=_parse_cell(fields, robot["start"], f"{where}: start", grid),
        goal=_parse_cell(fields, robot["goal"], f"{where}: goal", grid),
        speed=speed,
        acceleration=acceleration,
        deceleration=deceleration,
        type=fields.string(robot["type"], f"{where}: type") if "type" in robot else None,
    )


def _parse_limits(fields: _Fields, robot: Mapping[str, Any], where: str) -> tuple[float | None, float | None]:
    """A robot's ``acceleration`` and ``deceleration`` (length units / s^2), if given."""
    acceleration = fields.magnitude(robot["acceleration"], f"{where}: acceleration", zero=None) if "acceleration" in robot else None
    deceleration = fields.magnitude(robot["deceleration"], f"{where}: deceleration", zero=None) if "deceleration" in robot else None
    if deceleration is not None and acceleration is None:
        raise fields.fail(f"{where}: deceleration", "needs an acceleration too (the limits of a robot that changes speed gradually)")
    return acceleration, deceleration


def problem_from_data(data: Any, path: str | os.PathLike[str] = "<problem>") -> Problem | Scenario:
    """Validate parsed problem data; a ``workspace`` makes it a :class:`Scenario`."""
    fields = _Fields(Path(path))
    top = fields.mapping(data, "", PROBLEM_KEYS, {"operators"})
    operators, team = _parse_operators(fields, top["operators"])
    switch_time = fields.magnitude(top.get("switch_time", 0.0), "switch_time", zero="")
    workspace = _parse_workspace(fields, top["workspace"], Path(path).parent, operators, team) if "workspace" in top else None
    grid = None if workspace is None else workspace.grid
    if workspace is not None and workspace.scen_robots is not None:
        if "robots" in top:
            raise fields.fail("robots", "give either 'robots' or 'workspace: scen' with 'agents', not both")
        return Scenario(operators, switch_time, grid, workspace.scen_robots, workspace.robot_radius, workspace.collisions, team=team)
    if "robots" not in top:
        raise fields.fail("", "missing key 'robots'")
    raw_robots = fields.sequence(top["robots"], "robots")
    if not raw_robots:
        raise fields.fail("robots", "must list at least one robot")
    robots: list[Robot | RouteRequest] = []
    for i, raw in enumerate(raw_robots):
        where = _robot_label(i, raw)
        routed = isinstance(raw, Mapping) and ("start" in raw or "goal" in raw)
        fixed = isinstance(raw, Mapping) and ("length" in raw or "critical" in raw)
        if routed and fixed:
            raise fields.fail(where, "give either 'start' and 'goal' or 'length' and 'critical', not both")
        robots.append(_parse_request(fields, raw, where, grid) if routed else _parse_robot(fields, raw, where, ROBOT_KEYS))
    _unique_names(fields, robots)
    _check_needs(fields, robots, operators, team)
    if workspace is not None:
        if workspace.collisions:
            _distinct_ends(fields, robots)
        return Scenario(operators, switch_time, grid, tuple(robots), workspace.robot_radius, workspace.collisions, team=team)
    problem = Problem(operators=operators, robots=tuple(robots), switch_time=switch_time, team=team)
    _visible_stays(fields, problem)
    return problem


def _distinct_ends(fields: _Fields, robots: list[Robot | RouteRequest]) -> None:
    """Robots that share a map cannot start (or park) in one cell."""
    for what in ("start", "goal"):
        seen: dict[tuple[int, int], int] = {}
        for i, robot in enumerate(robots):
            if not isinstance(robot, RouteRequest):
                continue
            cell = getattr(robot, what)
            if cell in seen:
                j = seen[cell]
                raise fields.fail(
                    f"robots[{i}] ({robot.name}): {what}",
                    f"cell {list(cell)} is also the {what} of robots[{j}] ({robots[j].name}); robots kept apart need a cell each",
                )
            seen[cell] = i


def _visible_stays(fields: _Fields, problem: Problem) -> None:
    """Refuse a stay too short to be told apart from an instant at the mission's scale."""
    stays = sum(len(r.critical) for r in problem.robots)
    # Robots wait only while every operator is busy, so no plan of the solvers ends later
    # than the longest travel time plus every stay and switch one after another.
    horizon = max(r.length / r.speed for r in problem.robots)
    horizon += math.fsum(r.critical_time for r in problem.robots) + problem.switch_time * stays
    shortest = MIN_STAY_FRACTION * horizon
    for i, robot in enumerate(problem.robots):
        for k, (s, f) in enumerate(robot.critical):
            if (f - s) / robot.speed < shortest:
                raise fields.fail(
                    f"robots[{i}] ({robot.name}): critical[{k}]",
                    f"a stay of {_show((f - s) / robot.speed)} s is outside the supported range: stays must last at least "
                    f"{_show(shortest)} s, {_show(MIN_STAY_FRACTION)} of the mission's time bound ({_show(horizon)} s: "
                    "the longest travel time plus every stay and switch time)",
                )


def load_problem(path: str | os.PathLike[str]) -> Problem | Scenario:
    """Read and validate a problem file (YAML, or JSON by extension); with a ``workspace``
    it is a :class:`Scenario` whose robots still need routes.

    Raises
    ------
    InputError
        With a one-line message naming the file, the robot and the field.
    """
    return problem_from_data(read_document(path), path)


def problem_to_data(problem: Problem) -> dict[str, Any]:
    """The problem as plain data, in the problem-file schema."""
    return {
        "operators": [_operator_data(o) for o in problem.team] if problem.team else problem.operators,
        "switch_time": problem.switch_time,
        "robots": [_robot_to_data(r) for r in problem.robots],
    }


def _robot_to_data(robot: Robot) -> dict[str, Any]:
    data = {
        "name": robot.name,
        "length": robot.length,
        "speed": robot.speed,
        "critical": [
            [s, f] if robot.need(k) == Need() else {"span": [s, f], **({"skill": robot.need(k).skill} if robot.need(k).skill else {}), "operators": robot.need(k).operators}
            for k, (s, f) in enumerate(robot.critical)
        ],
    }
    if robot.type is not None:
        data["type"] = robot.type
    if robot.path is not None:
        data["path"] = [[x, y] for x, y in robot.path]
    if robot.starts_inside:
        data["starts_inside"] = True
    if robot.checks:
        data["checks"] = [{"at": c.position, **_supervision_to_data(c.supervision)} for c in robot.checks]
    if robot.acceleration is not None:
        data["acceleration"] = robot.acceleration
    if robot.deceleration is not None:
        data["deceleration"] = robot.deceleration
    return data


def _supervision_to_data(supervision: Distribution) -> dict[str, Any]:
    if supervision.dist != "lognormal":  # a constant is the uniform of one value
        return {"extra": [supervision.low, supervision.high]}
    return {"dist": "lognormal", "mean": supervision.mean, "sd": supervision.sd}


def plan_to_data(plan: Plan) -> dict[str, Any]:
    """The plan as plain data, in the ``attnplan.plan/1`` schema."""
    robots = []
    # Format 2 gives each breakpoint its speed (velocity-continuous motion); plans without
    # any are written as format 1, which every version reads.
    profiled = any(p.velocities is not None for p in plan.policies)
    for robot, policy in zip(plan.robots, plan.policies, strict=True):
        entry = _robot_to_data(robot)
        if policy.velocities is not None:
            entry["policy"] = [[t, x, v] for (t, x), v in zip(policy.breakpoints, policy.velocities, strict=True)]
        else:
            entry["policy"] = [[t, x] for t, x in policy.breakpoints]
        robots.append(entry)
    data = {
        "format": PLAN_FORMAT_2 if profiled else PLAN_FORMAT,
        "operators": [_operator_data(o) for o in plan.team] if plan.team else plan.operators,
        "switch_time": plan.switch_time,
        "makespan": plan.makespan,
        "lower_bound": plan.lower_bound,
        "status": plan.status,
        "solver": plan.solver,
        "stats": _stats_to_data(plan),
        "robots": robots,
        "attention": [
            {"operator": _operator_name(plan.team, a.operator), "robot": a.robot, "start": a.start, "end": a.end} for a in plan.attention
        ],
    }
    if plan.robot_radius is not None:  # robots sharing a map are discs (written only then)
        data["robot_radius"] = plan.robot_radius
    if plan.margin is not None:  # supervision padded around every stay (written only then)
        data["margin"] = {"seconds": plan.margin.seconds, "fraction": plan.margin.fraction}
    return data


def plan_from_data(data: Any, path: str | os.PathLike[str] = "<plan>") -> Plan:
    """Validate the structure of parsed plan data and build a :class:`Plan`.

    Only the file's form is checked here; whether the plan is valid is ``check.py``'s job.
    """
    fields = _Fields(Path(path))
    top = fields.mapping(data, "", PLAN_KEYS, PLAN_KEYS - {"stats", "switch_time", "robot_radius", "margin"})
    if top["format"] not in (PLAN_FORMAT, PLAN_FORMAT_2):
        raise fields.fail("format", f"must be {PLAN_FORMAT!r} or {PLAN_FORMAT_2!r}, not {kind_of(top['format'])}")
    profiled = top["format"] == PLAN_FORMAT_2
    operators, team = _parse_operators(fields, top["operators"])
    switch_time = fields.magnitude(top.get("switch_time", 0.0), "switch_time", zero="")
    status = top["status"]
    if status not in PLAN_STATUSES:
        raise fields.fail("status", f"must be one of {', '.join(PLAN_STATUSES)}, not {kind_of(status)}")
    stats, robust, before = _parse_stats(fields, top.get("stats", {}), path)
    robots, policies = [], []
    for i, raw in enumerate(fields.sequence(top["robots"], "robots")):
        where = _robot_label(i, raw)
        robot = _parse_robot(fields, raw, where, PLAN_ROBOT_KEYS)
        if "path" in raw:
            cells = []
            for k, cell in enumerate(fields.sequence(raw["path"], f"{where}: path")):
                if not isinstance(cell, list) or len(cell) != 2:
                    raise fields.fail(f"{where}: path[{k}]", f"must be a cell [x, y], not {kind_of(cell)}")
                # No grid is wider or taller than MAX_CELLS: larger numbers cannot be cells.
                cells.append(tuple(fields.integer(v, f"{where}: path[{k}]", minimum=0, maximum=MAX_CELLS) for v in cell))
            robot = replace(robot, path=tuple(cells))
        if "starts_inside" in raw:  # a routed robot parked in a dangerous start cell (workspace/critical.py)
            inside = raw["starts_inside"]
            if not isinstance(inside, bool):
                raise fields.fail(f"{where}: starts_inside", f"must be true or false, not {kind_of(inside)}")
            if inside and not (robot.critical and robot.critical[0][0] == 0):
                raise fields.fail(f"{where}: starts_inside", "a robot starts inside a critical segment only when its first one begins at 0")
            robot = replace(robot, starts_inside=inside)
        robots.append(robot)
        if "policy" not in raw:
            raise fields.fail(where, "missing key 'policy'")
        policies.append(_parse_policy(fields, raw["policy"], f"{where}: policy", profiled=profiled))
    _unique_names(fields, robots)
    attention = []
    for k, raw in enumerate(fields.sequence(top["attention"], "attention")):
        where = f"attention[{k}]"
        entry = fields.mapping(raw, where, ATTENTION_KEYS, ATTENTION_KEYS)
        if team:  # named operators are named in the attention list too
            name = fields.string(entry["operator"], f"{where}: operator")
            index = next((j for j, o in enumerate(team) if o.name == name), None)
            if index is None:
                raise fields.fail(f"{where}: operator", f"{name!r} is not one of the plan's operators")
        else:
            index = fields.integer(entry["operator"], f"{where}: operator", minimum=0, maximum=MAX_OPERATORS)
        attention.append(
            Attention(
                operator=index,
                robot=fields.string(entry["robot"], f"{where}: robot"),
                start=fields.plan_number(entry["start"], f"{where}: start"),
                end=fields.plan_number(entry["end"], f"{where}: end"),
            )
        )
    return Plan(
        operators=operators,
        switch_time=switch_time,
        robots=tuple(robots),
        policies=tuple(policies),
        attention=tuple(attention),
        makespan=fields.plan_number(top["makespan"], "makespan"),
        lower_bound=fields.plan_number(top["lower_bound"], "lower_bound"),
        status=status,
        solver=fields.string(top["solver"], "solver"),
        stats=dict(stats),
        robot_radius=fields.magnitude(top["robot_radius"], "robot_radius", zero=None) if "robot_radius" in top else None,
        margin=_parse_margin(fields, top["margin"]) if "margin" in top else None,
        team=team,
        robust=robust,
        before=before,
    )


def _operator_name(team: tuple[Operator, ...], index: int) -> str | int:
    return team[index].name if team and 0 <= index < len(team) else index


def _parse_margin(fields: _Fields, raw: Any) -> Margin:
    entry = fields.mapping(raw, "margin", MARGIN_KEYS, set())
    seconds = fields.magnitude(entry.get("seconds", 0.0), "margin: seconds", zero="no padding")
    fraction = fields.number(entry.get("fraction", 0.0), "margin: fraction")
    if not 0 <= fraction <= MAX_MARGIN_FRACTION:
        raise fields.fail("margin: fraction", f"must be between 0 and {MAX_MARGIN_FRACTION:g}, not {_show(fraction)}")
    return Margin(seconds, fraction)


# Items of a plan's free-form stats that figures and summaries read, with their types.
STATS_NUMBERS = ("seconds", "makespan_without_replanning", "time_saved", "schedule_lower_bound")
STATS_TEXTS = ("replan", "schedule_status")
# What a robust plan states it was made for (Plan.robust), first in stats.robust.
ROBUST_STATED = ("speed_noise", "stall_prob", "quantile", "scenarios", "level")


def _stats_to_data(plan: Plan) -> dict[str, Any]:
    """The plan's stats as its file holds them: with, in stats.robust, what a robust plan was
    made for (before what was measured), and the plan before re-planning as stats.before."""
    stats = dict(plan.stats)
    if plan.robust is not None:
        robust = plan.robust
        stated = {"speed_noise": robust.noise.speed_noise, "stall_prob": robust.noise.stall_prob, "quantile": robust.quantile,
                  "scenarios": robust.scenarios, "level": robust.level}
        stats["robust"] = {**stated, **stats.get("robust", {})}
    if plan.before is not None:
        stats["before"] = plan_to_data(plan.before)
    return stats


def _parse_robust(raw: Any) -> Robustness | None:
    """What stats.robust says a robust plan was made for; None when it says less (a plan file
    of another version: its stats stay free-form, and the plan is executed as a nominal one)."""
    if not isinstance(raw, Mapping) or not all(key in raw for key in ROBUST_STATED):
        return None
    numbers = [raw[key] for key in ROBUST_STATED]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in numbers) or not isinstance(raw["scenarios"], int):
        return None
    speed_noise, stall_prob, quantile, scenarios, level = numbers
    return Robustness(DriveNoise(speed_noise, stall_prob=stall_prob), quantile, scenarios, level=level)


def _parse_stats(fields: _Fields, raw: Any, path: str | os.PathLike[str]) -> tuple[dict[str, Any], Robustness | None, Plan | None]:
    """The plan's stats (free-form solver details, except the items that views read), what a
    robust plan was made for, and the plan before re-planning."""
    if not isinstance(raw, Mapping):
        raise fields.fail("stats", f"must be a mapping, not {kind_of(raw)}")
    for key in STATS_NUMBERS:
        if key in raw:
            fields.number(raw[key], f"stats: {key}")
    for key in STATS_TEXTS:
        if key in raw and not isinstance(raw[key], str):
            raise fields.fail(f"stats: {key}", f"must be a text, not {kind_of(raw[key])}")
    per_robot = raw.get("robots", {})
    if not isinstance(per_robot, Mapping) or not all(isinstance(entry, Mapping) for entry in per_robot.values()):
        raise fields.fail("stats: robots", "must map robot names to mappings of details")
    stats = dict(raw)
    # The plan without re-planning, drawn by the replan view: a plan in its own right.
    before = plan_from_data(stats.pop("before"), f"{path}: stats.before") if "before" in stats else None
    robust = _parse_robust(stats.get("robust"))
    if robust is not None:
        stats["robust"] = {k: v for k, v in stats["robust"].items() if k not in ROBUST_STATED}
    return stats, robust, before


def _parse_policy(fields: _Fields, raw: Any, where: str, *, profiled: bool = False) -> Policy:
    """Format 1: [time, arc length] pairs; format 2: also pieces' [time, arc length, speed]
    triples (a policy is all pairs or all triples)."""
    points = fields.sequence(raw, where)
    if not points:
        raise fields.fail(where, "must have at least one breakpoint")
    breakpoints, speeds = [], []
    width = len(points[0]) if profiled and isinstance(points[0], list) and len(points[0]) in (2, 3) else 2
    shape = "a triple [time, arc length, speed]" if width == 3 else "a pair [time, arc length]"
    for k, point in enumerate(points):
        if not isinstance(point, list) or len(point) != width:
            raise fields.fail(f"{where}[{k}]", f"must be {shape} like the first breakpoint, not {kind_of(point)}")
        breakpoints.append(
            (fields.plan_number(point[0], f"{where}[{k}]: time"), fields.plan_number(point[1], f"{where}[{k}]: arc length"))
        )
        if width == 3:
            speeds.append(fields.plan_number(point[2], f"{where}[{k}]: speed"))
    return Policy(tuple(breakpoints), tuple(speeds) if width == 3 else None)


def load_plan(path: str | os.PathLike[str]) -> Plan:
    """Read a plan file and validate its structure."""
    return plan_from_data(read_document(path), path)


def write_plan(plan: Plan, path: str | os.PathLike[str]) -> None:
    """Write a plan file atomically."""

    def dump(handle: Any) -> None:
        json.dump(plan_to_data(plan), handle, indent=1, allow_nan=False)
        handle.write("\n")

    write_atomic(path, dump)


def write_problem(problem: Problem, path: str | os.PathLike[str]) -> None:
    """Write a problem file atomically (JSON for ``.json``, YAML otherwise)."""
    write_data(problem_to_data(problem), path)


def write_data(data: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """Write problem-file data atomically (JSON for ``.json``, YAML otherwise)."""

    def dump(handle: Any) -> None:
        if Path(path).suffix.lower() == ".json":
            json.dump(data, handle, indent=1, allow_nan=False)
            handle.write("\n")
        else:
            yaml.safe_dump(data, handle, sort_keys=False, default_flow_style=None)

    write_atomic(path, dump)


TREE_FORMAT = "attnplan.tree/1"


def write_tree(tree: Any, robots: list[str], path_in_space: Any, path: str | os.PathLike[str]) -> None:
    """Write an Attention RRT* tree (nodes, parents, costs, and the found path) as JSON."""
    data = {
        "format": TREE_FORMAT,
        "robots": robots,
        "nodes": tree.nodes.tolist(),
        "parents": tree.parents.tolist(),
        "costs": tree.costs.tolist(),
        "path": None if path_in_space is None else [list(map(float, p)) for p in path_in_space],
    }

    def dump(handle: Any) -> None:
        json.dump(data, handle, allow_nan=False)
        handle.write("\n")

    write_atomic(path, dump)


def load_tree(path: str | os.PathLike[str]) -> SavedTree:
    """Read a tree written by :func:`write_tree`, checking its form (one clear error per fault)."""
    fields = _Fields(Path(path))
    top = fields.mapping(read_document(path), "", {"format", "robots", "nodes", "parents", "costs", "path"}, {"format", "robots", "nodes", "parents"})
    if top["format"] != TREE_FORMAT:
        raise fields.fail("format", f"must be {TREE_FORMAT!r}, not {kind_of(top['format'])}")
    robots = tuple(fields.string(name, f"robots[{i}]") for i, name in enumerate(fields.sequence(top["robots"], "robots")))
    try:
        import numpy as np  # here: only trees need it

        nodes = np.array(fields.sequence(top["nodes"], "nodes"), dtype=float).reshape(-1, len(robots))
        parents = np.array(fields.sequence(top["parents"], "parents"), dtype=int).reshape(-1)
        raw_path = top.get("path")
        tree_path = None if raw_path is None else np.array(raw_path, dtype=float).reshape(-1, len(robots))
    except (TypeError, ValueError, OverflowError):
        raise fields.fail("nodes", f"must be lists of {len(robots)} numbers, with one integer parent per node") from None
    if len(parents) != len(nodes) or (len(parents) and (parents.min() < -1 or parents.max() >= len(nodes))):
        raise fields.fail("parents", f"must hold one index in -1..{len(nodes) - 1} per node")
    return SavedTree(robots, nodes, parents, tree_path)
