"""Task ``tiny_loop_v0``: the competition on the ``tiny_loop`` scenario (docs/tasks.md).

``parallel_env(team="convoy", n_robots=None, action_mode="guided", render_mode=None, **sections)``,
``env(...)`` (AEC) and ``raw_env(...)``, as in PettingZoo's environment modules.
"""

from coopnav_env.tasks.registry import task_api

parallel_env, raw_env, env = task_api("tiny_loop")
