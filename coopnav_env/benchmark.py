"""Throughput benchmark: prints JSON with env steps/s.

``python -m coopnav_env.benchmark`` measures the default configuration (3 robots,
1024 particles, 64 rays), sweeps particles (256, 1024, 4096) and robots
(1, 2, 3, 4, 8), and, when ``mpe2`` is installed, MPE2 simple_spread with random
actions in the same run. Actions are pre-drawn so their sampling is not timed.
"""

from __future__ import annotations

import json
import platform
import time
from typing import Any

import numpy as np

import coopnav_env
from coopnav_env.command_line import make_parser


def env_steps_per_second(steps: int, seed: int = 0, **config: Any) -> float:
    """Steps/s of ``parallel_env(**config)`` under uniform random actions (after a warm-up).

    Timed by this process's CPU time: on a shared machine wall time also counts the
    time other processes hold the core. ``wall_steps_per_second`` gives wall time.
    """
    return _steps_per_second(steps, seed, time.process_time, **config)


def wall_steps_per_second(steps: int, seed: int = 0, **config: Any) -> float:
    """As :func:`env_steps_per_second`, timed by the wall clock."""
    return _steps_per_second(steps, seed, time.perf_counter, **config)


def _steps_per_second(steps: int, seed: int, clock: Any, **config: Any) -> float:
    env = coopnav_env.parallel_env(**config)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (steps, env.config.n_robots, 2)).astype(np.float32)
    agents = env.possible_agents
    for k in range(min(50, steps)):  # warm-up: numba kernels load, caches fill
        env.step({a: actions[k, i] for i, a in enumerate(agents)})
    env.reset(seed=seed)
    start = clock()
    for k in range(steps):
        if not env.agents:
            env.reset()
        env.step({a: actions[k, i] for i, a in enumerate(agents)})
    elapsed = clock() - start
    env.close()
    return steps / elapsed


def mpe2_steps_per_second(steps: int, seed: int = 0) -> float | None:
    """Steps/s of MPE2 simple_spread (3 agents, continuous) or None without mpe2."""
    try:
        from mpe2 import simple_spread_v3
    except ImportError:
        return None
    env = simple_spread_v3.parallel_env(continuous_actions=True, max_cycles=steps + 1)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    actions = [{a: rng.uniform(s.low, s.high).astype(np.float32) for a, s in spaces.items()} for _ in range(steps)]
    start = time.process_time()
    for k in range(steps):
        if not env.agents:
            env.reset()
        env.step(actions[k])
    return steps / (time.process_time() - start)


def run(steps: int, sweep_steps: int) -> dict[str, Any]:
    """All figures of the benchmark as a dict."""
    default = env_steps_per_second(steps)
    result: dict[str, Any] = {
        "machine": {"python": platform.python_version(), "processor": platform.machine()},
        "clock": "process CPU time (wall-clock figure beside it)",
        "default_config": {
            "n_robots": 3,
            "n_particles": 1024,
            "n_rays": 64,
            "steps_per_s": round(default, 1),
            "wall_steps_per_s": round(wall_steps_per_second(steps), 1),
        },
        "particles_sweep": {
            str(m): round(env_steps_per_second(sweep_steps, filter={"n_particles": m}), 1) for m in (256, 1024, 4096)
        },
        "robots_sweep": {
            str(n): round(env_steps_per_second(sweep_steps, n_robots=n), 1) for n in (1, 2, 3, 4, 8)
        },
        "numpy_backend_default_config": round(env_steps_per_second(sweep_steps, backend="numpy"), 1),
    }
    mpe2 = mpe2_steps_per_second(steps)
    if mpe2 is not None:
        result["mpe2_simple_spread_steps_per_s"] = round(mpe2, 1)
        result["ratio_to_mpe2"] = round(default / mpe2, 3)
    return result


def main(argv: list[str] | None = None) -> None:
    parser = make_parser("bench", __doc__)
    parser.add_argument("--steps", type=int, default=3000, help="steps for the default configuration")
    parser.add_argument("--sweep-steps", type=int, default=1000, help="steps for each sweep point")
    args = parser.parse_args(argv)
    print(json.dumps(run(args.steps, args.sweep_steps), indent=2))


if __name__ == "__main__":
    main()
