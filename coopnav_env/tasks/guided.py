"""Guided action modes: the policy picks speed, a lateral offset and (``guided_hold``) a beacon hold.

A guided action ``a = [a_speed, a_offset]`` in ``[-1, 1]^2`` means speed
fraction ``(a_speed + 1) / 2`` in [0, 1] (mode ``guided_stop``: ``clip(a_speed, 0, 1)``;
below ``STOP_FRACTION``: stop and serve as a beacon for the others) and lateral
offset ``a_offset * max_offset_m`` [m] from the reference path (positive: left of
the direction of travel). Steering is the paper's navigation,
:class:`coopnav_env.nav.navigation.PathFollower` (pure pursuit blended with laser
avoidance; E x N robots at once in :class:`coopnav_env.tasks.batch_task.BatchTask`), run on the
robot's *estimated* pose and measured laser ranges decoded
from its observation, never on ground truth.

Mode ``guided_hold`` adds a third component ``a_hold`` in [-1, 1]: above
``hold_threshold`` a free robot starts a *hold*, standing still as a beacon for at
least ``min_hold_s`` [s] whatever its other actions say; a hold that ends while
``a_hold`` still asks for one continues for another ``min_hold_s``. Taking turns at being
the beacon is one decision per hold instead of one per step, which is what exploring
policies find (a per-step stop, ``guided_stop``, mostly learned to crawl).

With ``max_wait_s`` (every guided mode) a standstill has a maximum: a robot stopped (speed below
``STOP_FRACTION`` or holding) for that long drives at full speed for a third of it before it may stop
again (:class:`coopnav_env.tasks.batch_task.BatchTask`), so a waiting robot cannot stall for good.

The offset is applied by handing the follower the estimated pose shifted by
``-offset`` along the path normal: pure pursuit then converges to the path
displaced by ``+offset``, and the follower's progress stays on the path.

What a robot broadcasts to its teammates each step (:func:`broadcast_rows`): its
commanded speed and steering, whether it holds and for how much longer, and its
estimated position along its route. All of it is known to the robot itself (commands,
its own estimate), none of it is ground truth. From observation version 2 each robot also reports its
*estimated laps*: the distance its estimate has advanced along its route, over the route's length times the
laps required, clipped to [0, 1]. :func:`task_parts` lists the observation parts a task appends to the env's
(agent id, route features and, from observation version 1, the robot's own hold and its teammates'
broadcasts, from version 2 its own and its teammates' estimated laps); :func:`action_space_for` gives each
mode's action space.
"""

from __future__ import annotations

import gymnasium
import numpy as np

from coopnav_env.filter.kinematics import FloatArray

STOP_FRACTION = 0.05  # speed fractions below this stop the robot outright (no reversing manoeuvres)
GUIDED_MODES = ("guided", "guided_stop", "guided_hold")
ACTION_SIZES = {"direct": 2, "guided": 2, "guided_stop": 2, "guided_hold": 3}  # action components per mode
MIN_HOLD_S = 3.0  # a hold lasts at least this long [s]: long enough for a mover to gain from the beacon
HOLD_THRESHOLD = 0.5  # a_hold above this starts a hold (an untrained Gaussian policy asks in ~31 % of free steps)
BROADCAST_SIZE = 5  # per robot: speed, steering, holding, hold left, route position
N_ROUTE_FEATURES = 5
# 0: agent id and route features; 1: also the robot's own hold and its teammates' broadcasts; 2: also the
# estimated laps of the robot and of each teammate (who has driven its loop: what taking turns needs).
OBSERVATION_VERSION = 2
OBSERVATION_VERSIONS = (0, 1, 2)


def task_parts(version: int, n_robots: int) -> list[tuple[str, int, float, float]]:
    """The observation parts a task appends to the env's, ``(name, width, low, high)``, for ``version``.

    Raises:
        ValueError: for an unknown version.
    """
    if version not in OBSERVATION_VERSIONS:
        raise ValueError(f"observation_version must be one of {OBSERVATION_VERSIONS}, got {version!r}")
    parts = [("agent_id", n_robots, 0.0, 1.0), ("route", N_ROUTE_FEATURES, -1.0, 1.0)]
    if version >= 1:
        parts += [("hold", 2, 0.0, 1.0), ("teammate_broadcast", BROADCAST_SIZE * (n_robots - 1), -1.0, 1.0)]
    if version >= 2:
        parts += [("lap", 1, 0.0, 1.0), ("teammate_lap", n_robots - 1, 0.0, 1.0)]
    return parts


def action_space_for(mode: str) -> gymnasium.spaces.Box:
    """The action space of ``mode``: ``[-1, 1]^k`` with k = 2 (``guided_hold``: 3)."""
    if mode not in ACTION_SIZES:
        raise ValueError(f"action_mode must be one of {tuple(ACTION_SIZES)}, got {mode!r}")
    return gymnasium.spaces.Box(-1.0, 1.0, (ACTION_SIZES[mode],), dtype=np.float32)




def broadcast_rows(rows: FloatArray) -> FloatArray:
    """Per robot, its teammates' broadcasts in agent order (self skipped), flattened: ``(N, 5 (N - 1))``.

    ``rows`` is ``(N, BROADCAST_SIZE)``: commanded speed and steering fractions in [-1, 1], holding
    (0/1), hold steps still to come / the minimum hold in [0, 1), estimated route position
    ``2 s / L - 1`` in [-1, 1].
    """
    n = len(rows)
    _, other = np.nonzero(~np.eye(n, dtype=bool))  # row-major: teammates in index order, self skipped
    return np.asarray(rows)[other].reshape(n, -1) if n > 1 else np.zeros((n, 0))
