"""True route progress of one robot along its reference path (for reward and metrics).

Progress is the signed arc length [m] along the robot's :class:`coopnav_env.nav.paths.Path`,
from its *true* position (ground truth is allowed in rewards, never in
observations). The projection is searched near the last one, so a
self-approaching path (Daisy) cannot be short-cut by a jump to another petal.
Progress is credited only while the robot is within ``corridor_m`` of the path:
a robot that drives a shortcut far from its route earns nothing for it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coopnav_env.nav.paths import Path

LAP_FRACTION = 0.95  # credited progress that closes a lap: leaves room for detours around obstacles


@dataclass
class ProgressTracker:
    """Credited progress [m] of one robot along ``path``, unwrapped across laps."""

    path: Path
    max_step_m: float  # a larger jump in one step is a projection glitch and is clipped [m]
    corridor_m: float = 2.5  # half-width of the band in which progress counts [m]
    s_m: float = 0.0  # arc length of the last projection [m]
    total_m: float = 0.0  # credited progress since reset [m]

    def reset(self, xy: np.ndarray) -> None:
        self.s_m = self.path.nearest(xy)
        self.total_m = 0.0

    def step(self, xy: np.ndarray) -> float:
        """Update with the true position ``xy`` [m]; returns this step's credited progress [m]."""
        s = self.path.nearest(xy, self.s_m, window_m=max(3.0, 4 * self.max_step_m))
        delta = float(np.clip(self.path.progress_delta(self.s_m, s), -self.max_step_m, self.max_step_m))
        self.s_m = s
        if float(np.linalg.norm(self.path.point(s) - xy)) > self.corridor_m:
            delta = 0.0
        self.total_m += delta
        return delta

    @property
    def laps(self) -> float:
        """Completed laps: credited progress over ``LAP_FRACTION`` of the path length."""
        return self.total_m / (LAP_FRACTION * self.path.length)
