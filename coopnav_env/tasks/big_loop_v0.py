"""Task ``big_loop_v0``: the competition on the ``big_loop`` scenario (docs/tasks.md).

``parallel_env(team="convoy", n_robots=None, action_mode="guided", render_mode=None, **sections)``,
``env(...)`` (AEC) and ``raw_env(...)``, as in PettingZoo's environment modules;
``vector_env(n_envs, ...)``: E copies stepped together as arrays.
"""

from coopnav_env.tasks.registry import task_api, task_vector_api

parallel_env, raw_env, env = task_api("big_loop")
vector_env = task_vector_api("big_loop")
