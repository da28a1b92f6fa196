"""Progress along a reference path: the one tracker for navigation, rewards and metrics.

Progress is the signed arc length [m] along a :class:`~coopnav_env.nav.paths.Path`,
unwrapped across laps. Each projection is searched within ``window_m`` of the
last one, so a self-approaching path (the Daisy) cannot be short-cut by a jump to
another petal. Navigation feeds it estimated poses; the task's reward and the
experiments' metrics feed it true poses (ground truth allowed there, never in
observations). Optionally a step's progress is clipped to ``max_step_m`` (a larger
jump is a projection glitch) and credited only within ``corridor_m`` of the path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.nav.nav_kernels import nearest, packed_path, track
from coopnav_env.nav.paths import Path


@dataclass
class ProgressTracker:
    """Progress [m] of one robot along ``path``.

    Args:
        path: the reference path.
        window_m: half-width of the arc-length window searched around the last projection [m].
        max_step_m: a step's progress is clipped to this [m] (``inf``: no clipping).
        corridor_m: progress counts only within this distance of the path [m] (``inf``: everywhere).
    """

    path: Path
    window_m: float = 6.0
    max_step_m: float = math.inf
    corridor_m: float = math.inf
    s_m: float | None = None  # arc length of the last projection [m]; None before the first position
    total_m: float = 0.0  # progress since reset [m]

    def reset(self, xy: FloatArray | None = None) -> None:
        """Forget progress; with ``xy`` [m], start from its nearest path point."""
        self.s_m = None if xy is None else float(nearest(*packed_path(self.path), float(xy[0]), float(xy[1]), 0.0, 0.0, False))
        self.total_m = 0.0

    def step(self, xy: FloatArray) -> float:
        """Project ``xy`` [m] near the last projection; returns this step's credited progress [m].

        The compiled :func:`coopnav_env.nav.nav_kernels.track`, as the batched task envs run it.
        """
        if self.s_m is None:
            self.reset(xy)
            return 0.0
        s, delta = track(*packed_path(self.path), float(xy[0]), float(xy[1]), self.s_m, self.window_m, self.max_step_m,
                         self.corridor_m)
        self.s_m = float(s)
        self.total_m += float(delta)
        return float(delta)

    @property
    def loops(self) -> float:
        """Loops completed (closed path) or fraction travelled (open path)."""
        return self.total_m / self.path.length
