"""Transports between the controller and the robots: in-process, TCP on loopback, serial.

All carry the same messages: one JSON object per line (UTF-8, ``\\n``-terminated). The
controller's commands carry sequence numbers that the robots' ``state`` answers acknowledge;
retries and timeouts live in the controller (``controller.py``), so every transport gets
them. A connection starts with ``hello`` (robot name, shared secret, and the robot's state
when it has one) and is answered by ``welcome`` or ``refused``.
"""

from __future__ import annotations

import json
import logging
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

# Longest line accepted from a peer: a state message is about 250 bytes.
MAX_LINE = 64 * 1024


class InProcessLink:
    """Messages inside one process (simulation): each lost with ``loss``, else delivered after
    ``latency`` plan seconds, in order per channel."""

    def __init__(self, loss: float, latency: float, rng: np.random.Generator) -> None:
        self.loss, self.latency, self.rng = loss, latency, rng
        self.last: dict[Any, float] = {}
        self.sent = 0
        self.lost = 0

    def transmit(self, now: float, channel: Any) -> float | None:
        """Arrival time of a message sent now on ``channel``, or None when it is lost."""
        self.sent += 1
        if self.loss > 0 and self.rng.random() < self.loss:
            self.lost += 1
            return None
        arrival = max(now + self.latency, self.last.get(channel, 0.0))
        self.last[channel] = arrival
        return arrival


def encode(message: dict[str, Any]) -> bytes:
    """One message as one line."""
    return (json.dumps(message, separators=(",", ":"), allow_nan=False) + "\n").encode()


def decode(line: bytes) -> Any:
    """The JSON value of one line; ValueError when it is not JSON."""
    return json.loads(line.decode("utf-8"))
