"""The messages between the controller and the robots, on every link.

One JSON object per line (UTF-8, ``\\n``-terminated), at most :data:`MAX_LINE` bytes. The
controller's commands (``step``, ``turn``, ``wait``, ``query``) carry sequence numbers that
the robots' ``state`` answers acknowledge in ``ack``; :func:`validate_state` checks a state
field by field. Retries and timeouts live in the controller (``controller.py``), so every
link gets them. On TCP and serial a connection starts with a handshake and every later
message carries a tag (``authentication.py``, ``sessions.py``).
"""

from __future__ import annotations

import json
from typing import Any

from ..waypoints import Route

# Longest line accepted from a peer: a state message is about 250 bytes.
MAX_LINE = 64 * 1024


def encode(message: dict[str, Any]) -> bytes:
    """One message as one line."""
    return (json.dumps(message, separators=(",", ":"), allow_nan=False) + "\n").encode()


def decode(line: bytes) -> Any:
    """The JSON value of one line; ValueError when it is not JSON (or nested too deeply)."""
    try:
        return json.loads(line.decode("utf-8"))
    except RecursionError:
        raise ValueError("nested too deeply") from None


# What the controller sends: (robot, message) pairs.
Outgoing = list[tuple[str, dict[str, Any]]]


class MessageError(ValueError):
    """A message from a robot that the controller cannot use (malformed or unknown type)."""


_REQUIRED = ("seq", "robot", "waypoint", "heading", "sensor", "busy")
_SENSORS = {"centred", "left_of_line", "right_of_line", "intersection", "unknown"}


def validate_state(message: Any, route: Route) -> dict[str, Any]:
    """The robot's ``state`` message, checked field by field; :class:`MessageError` if not."""
    if not isinstance(message, dict):
        raise MessageError(f"a message must be a JSON object, not {type(message).__name__}")
    kind = message.get("type")
    if kind != "state":
        raise MessageError(f"unknown message type {kind!r}")
    try:
        seq, robot, k, h, sensor, busy = (message[key] for key in _REQUIRED)
    except KeyError:
        missing = set(_REQUIRED) - set(message)
        raise MessageError(f"state message without {', '.join(sorted(missing))}") from None
    # type() is int, not isinstance: JSON's true and false are no numbers here.
    if not isinstance(robot, str):
        raise MessageError("state message: robot must be a name")
    if type(k) is not int or not 0 <= k < len(route.positions):
        raise MessageError(f"state message: waypoint {k!r} is not in 0..{route.last}")
    if type(h) is not int or not 0 <= h < 8:
        raise MessageError(f"state message: heading {h!r} is not in 0..7")
    if sensor not in _SENSORS:
        raise MessageError(f"state message: unknown sensor state {sensor!r}")
    if busy is not True and busy is not False:
        raise MessageError("state message: busy must be true or false")
    if type(seq) is not int:
        raise MessageError(f"state message: seq {seq!r} is not a whole number")
    ack = message.get("ack")
    if ack is not None and type(ack) is not int:
        raise MessageError("state message: ack must be a sequence number or null")
    return {
        "type": kind, "seq": seq, "robot": robot, "ack": ack, "waypoint": k, "cell": message.get("cell"), "heading": h,
        "position": message.get("position"), "sensor": sensor, "busy": busy, "activity": message.get("activity"),
    }
