"""End-to-end PPO throughput as JSON.

    python -m training.benchmark --scenario short_loop --n-robots 2 --timesteps 8192
    python -m training.benchmark --scenario short_loop --n-robots 3 --n-envs 32 --batched --timesteps 65536
    python -m training.benchmark --scenario short_loop --n-robots 3 --n-envs 32 --batched --workers 2 --timesteps 65536

``agent_steps_per_s`` counts every robot's step (PPO samples), including
rollout collection, the guided controller and the PPO updates, after a few untimed warm-up steps
(``warm_up_s``: worker processes starting and numba kernels loading, or compiling on a fresh checkout);
``task_agent_steps_per_s`` is the task alone with a constant guided action (``--batched``: the
task vector env of ``--n-envs`` copies, as training steps it).
"""

from __future__ import annotations

import json
import os
import platform
import time
from typing import Any

import numpy as np
import torch

from coopnav_env import SCENARIOS, CoopNavTaskEnv, make_parser
from coopnav_env.sim.sharded import vector_env_of
from coopnav_env.tasks.task_vector_env import VectorCoopNavTaskEnv
from training.train import make_model, task_arguments

WARM_UP_STEPS = 3  # untimed steps before PPO (kernels loaded in every worker)


def task_throughput(scenario_name: str, n_robots: int, action_mode: str, steps: int, n_envs: int | None = None,
                    workers: int = 1) -> float:
    """Agent-steps/s (wall time) of the task alone (no learning), constant action.

    ``n_envs``: the task vector env of that many copies, split across ``workers`` processes if > 1.
    """
    if n_envs is not None:
        kwargs = task_arguments(scenario_name, action_mode, n_robots)
        vector = vector_env_of(VectorCoopNavTaskEnv, n_envs, workers, **kwargs)
        vector.reset(seed=0)
        action = np.tile([0.5, 0.0], (n_envs, vector.n_agents, 1))
        rounds = max(steps // n_envs, 10)
        for _ in range(3):  # warm-up: each worker loads its compiled kernels on its first steps
            vector.step(action)
        start = time.perf_counter()
        for _ in range(rounds):
            vector.step(action)
        rate = rounds * n_envs * vector.n_agents / (time.perf_counter() - start)
        vector.close()
        return rate
    task = CoopNavTaskEnv(**task_arguments(scenario_name, action_mode, n_robots))
    task.reset(seed=0)
    start, done = time.perf_counter(), 0
    while done < steps:
        if not task.agents:
            task.reset()
        task.step({a: np.array([0.5, 0.0]) for a in task.agents})
        done += 1
    return steps * len(task.possible_agents) / (time.perf_counter() - start)


def warm_up(model: Any, steps: int = WARM_UP_STEPS) -> None:
    """Step ``model``'s env a few times (zero actions) so every process has loaded or compiled its numba kernels.

    A fresh checkout compiles them on first use, in each worker: seconds that belong to the install, not to the
    throughput. ``learn`` resets the env again, so the timed run starts from a fresh episode.
    """
    venv = model.get_env()
    venv.reset()
    zeros = np.zeros((venv.num_envs, *venv.action_space.shape), dtype=venv.action_space.dtype)
    for _ in range(steps):
        venv.step(zeros)


def main(argv: list[str] | None = None) -> None:
    parser = make_parser("train-bench", __doc__)
    parser.add_argument("--scenario", default="short_loop", choices=sorted(SCENARIOS), help="scenario")
    parser.add_argument("--n-robots", type=int, default=2, help="team size")
    parser.add_argument("--action-mode", choices=("guided", "direct"), default="guided")
    parser.add_argument("--timesteps", type=int, default=8192, help="agent-steps of PPO to time")
    parser.add_argument("--n-envs", type=int, default=2, help="task copies")
    parser.add_argument("--subprocess", action="store_true", help="run task copies in subprocesses")
    parser.add_argument("--batched", action="store_true", help="step the copies as one task vector env")
    parser.add_argument("--workers", type=int, default=1, help="with --batched: processes the copies are split across")
    parser.add_argument("--n-steps", type=int, default=None, help="PPO rollout steps per slot (default: train's)")
    args = parser.parse_args(argv)
    ppo = {} if args.n_steps is None else {"n_steps": args.n_steps}
    model = make_model(args.scenario, args.action_mode, args.n_envs, seed=0, n_robots=args.n_robots, subprocess=args.subprocess,
                       batched=args.batched, workers=args.workers, **ppo)
    start = time.perf_counter()
    warm_up(model)
    startup_s = time.perf_counter() - start
    start = time.perf_counter()
    model.learn(args.timesteps)
    seconds = time.perf_counter() - start
    env = model.get_env()
    assert env is not None
    env.close()
    result = {
        "scenario": args.scenario,
        "n_robots": args.n_robots,
        "action_mode": args.action_mode,
        "n_envs": args.n_envs,
        "subprocess": args.subprocess,
        "batched": args.batched,
        "workers": args.workers,
        "n_steps": model.n_steps,
        "timesteps": int(model.num_timesteps),
        "warm_up_steps": WARM_UP_STEPS,
        "warm_up_s": round(startup_s, 2),  # untimed: workers starting, kernels loading (compiling on a fresh checkout)
        "seconds": round(seconds, 2),
        "agent_steps_per_s": round(model.num_timesteps / seconds, 1),
        "task_agent_steps_per_s": round(task_throughput(args.scenario, args.n_robots, args.action_mode, 1000,
                                                        args.n_envs if args.batched else None, args.workers), 1),
        "torch_threads": torch.get_num_threads(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
