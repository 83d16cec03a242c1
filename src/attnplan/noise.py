"""The drive noise: how a robot's driving departs from its plan, one step of its route at a time.

One model for planning and simulation: the simulated drive (execution/robot.py) draws each
step from it (:meth:`DriveNoise.draw_step`), and robust plans sample many executions of
every step from it at once (planning.robust.sample_step_times) to reserve time for them.
This module imports nothing else, so that model.py can hold it in plans without numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class DriveNoise:
    """Per step of its route a robot drives at ``speed_factor`` * exp(``speed_noise`` * N(0, 1))
    times its planned speed (median as planned when the factor is 1), so the step takes its
    planned time divided by that; with probability ``stall_prob`` the step first stalls for
    uniform(``stall_min``, ``stall_max``) seconds.
    """

    speed_noise: float = 0.0
    stall_prob: float = 0.0
    stall_min: float = 1.0
    stall_max: float = 10.0
    speed_factor: float = 1.0  # systematic (0.5: always half as fast)

    def draw_step(self, rng: Any) -> tuple[float, float]:
        """One step's speed factor and stall in seconds (``rng``: a numpy Generator)."""
        factor = self.speed_factor * (math.exp(self.speed_noise * float(rng.standard_normal())) if self.speed_noise > 0 else 1.0)
        stalls = self.stall_prob > 0 and rng.random() < self.stall_prob
        return factor, float(rng.uniform(self.stall_min, self.stall_max)) if stalls else 0.0
