"""Range-bearing detections among the fixed beacon and the robots: what the filter consumes.

Detections are matrices over ``K = N + 1`` entities: index 0 is the fixed
beacon (paper: robot 1), indexes 1..N are the robots. ``visible[a, b]`` is the
paper's ``V_ab``: observer ``a`` detects ``b``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.filter.kinematics import FloatArray

BEACON = 0


@dataclass(frozen=True)
class Detections:
    """Range-bearing detections among the beacon (index 0) and the robots (1..N).

    Attributes:
        visible: ``(K, K)`` bool, ``visible[a, b]`` = observer a detects b (V_ab).
        ranges: ``(K, K)`` measured range [m] (meaningful where visible).
        bearings: ``(K, K)`` measured bearing [rad] in a's frame (where visible).
    """

    visible: NDArray[np.bool_]
    ranges: FloatArray
    bearings: FloatArray

    @property
    def n_robots(self) -> int:
        return int(self.visible.shape[0]) - 1
