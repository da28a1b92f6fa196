"""The task layer: scenarios, teams, the competition reward and one PettingZoo module per task.

``from coopnav_env.tasks import short_loop_v0; env = short_loop_v0.parallel_env(team="convoy", n_robots=3)``.
Importing this package registers every task with PettingZoo and Gymnasium (:mod:`coopnav_env.tasks.registry`).
"""

from coopnav_env.tasks import big_loop_v0, daisy_v0, far_loop_v0, short_loop_v0, tiny_loop_v0
from coopnav_env.tasks.registry import register_all

__all__ = ["big_loop_v0", "daisy_v0", "far_loop_v0", "short_loop_v0", "tiny_loop_v0"]

register_all()
