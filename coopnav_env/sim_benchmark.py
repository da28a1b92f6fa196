"""Micro-benchmark of the batched simulation (physics, laser, detections): prints JSON.

``python -m coopnav_env.sim_benchmark`` times, per env-step, ``BatchWorld.advance``
(with the pose and collision reads), ``BatchLaserScanner.scan`` and
``detect_batch`` for E = 1, 16, 64, 256 envs of the default configuration, with
1 and 2 numba threads, plus E separate single-env calls (``--loop``) for
comparison. Each figure carries the 1-minute load average beside it: on a shared
machine the CPU time (``time.process_time``, all threads of this process) is the
figure for one thread, the wall time the figure for two.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from coopnav_env.backend import NUMBA_AVAILABLE
from coopnav_env.config import build_config
from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.sim.sensors import BatchLaserScanner, LaserScanner, detect, detect_batch
from coopnav_env.sim.world import BatchWorld, default_start_poses

STAGES = ("advance", "scan", "detect")


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def _set_threads(n_threads: int) -> None:
    if NUMBA_AVAILABLE:
        import numba

        numba.set_num_threads(min(n_threads, numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]


Stage = Callable[[FloatArray, FloatArray], None]


def _stage_functions(
    world: BatchWorld, laser: BatchLaserScanner, rngs: list[np.random.Generator], loop: bool
) -> dict[str, Stage]:
    """``advance``, ``scan``, ``detect`` of one env-step, batched or as E single-env calls (``loop``)."""
    config, dt = world.config, world.config.dt_s
    lasers = [LaserScanner(config, w) for w in world.worlds]

    def advance(speed: FloatArray, steering: FloatArray) -> None:
        if not loop:
            world.advance(speed, steering, dt)
            world.robot_poses()
            world.collisions()
            return
        for e, w in enumerate(world.worlds):
            w.advance(speed[e], steering[e], dt)
            w.robot_poses()
            w.collisions()

    def scan(speed: FloatArray, steering: FloatArray) -> None:
        if not loop:
            laser.scan(world.robot_poses(), rngs)
            return
        for las, w, rng in zip(lasers, world.worlds, rngs):
            las.scan(w.robot_poses(), rng)

    def detections(speed: FloatArray, steering: FloatArray) -> None:
        if not loop:
            detect_batch(config, world, world.robot_poses(), rngs)
            return
        for w, rng in zip(world.worlds, rngs):
            detect(config, w, w.robot_poses(), rng)

    return {"advance": advance, "scan": scan, "detect": detections}


def measure(n_envs: int, n_threads: int, env_steps: int = 4000, loop: bool = False, seed: int = 0) -> dict[str, Any]:
    """Per-env-step cost [us] of each stage for ``n_envs`` default envs (CPU and wall time)."""
    _set_threads(n_threads)
    config = build_config()
    steps = max(10, env_steps // n_envs)
    rss = _rss_mb()
    rngs = [np.random.default_rng([seed, e]) for e in range(n_envs)]
    world = BatchWorld.build(config, default_start_poses(config), rngs)
    laser = BatchLaserScanner(config, world)
    rss_per_env = (_rss_mb() - rss) / n_envs
    inputs = np.random.default_rng(seed)
    speed = inputs.uniform(0.2, 1.0, (steps + 3, n_envs, config.n_robots))
    steering = inputs.uniform(-0.5, 0.5, (steps + 3, n_envs, config.n_robots))
    stages = _stage_functions(world, laser, rngs, loop)
    for k in range(3):  # warm-up: kernels load, buffers grow
        for fn in stages.values():
            fn(speed[k], steering[k])
    cpu = dict.fromkeys(STAGES, 0.0)
    wall = dict.fromkeys(STAGES, 0.0)
    for k in range(3, steps + 3):
        for name, fn in stages.items():
            c0, w0 = time.process_time(), time.perf_counter()
            fn(speed[k], steering[k])
            cpu[name] += time.process_time() - c0
            wall[name] += time.perf_counter() - w0
    n = steps * n_envs
    return {
        "n_envs": n_envs,
        "numba_threads": n_threads,
        "mode": "loop of single envs" if loop else "batched",
        "env_steps": n,
        "load_1min": round(os.getloadavg()[0], 2),
        "cpu_us_per_env_step": {k: round(v / n * 1e6, 2) for k, v in cpu.items()},
        "wall_us_per_env_step": {k: round(v / n * 1e6, 2) for k, v in wall.items()},
        "rss_mb_per_env": round(rss_per_env, 3),
    }


def run(env_counts: tuple[int, ...], threads: tuple[int, ...], env_steps: int, loop: bool) -> dict[str, Any]:
    """All figures as a dict (machine, load before, then one entry per setting)."""
    result: dict[str, Any] = {
        "machine": {"python": platform.python_version(), "processor": platform.machine(), "cpus": os.cpu_count()},
        "config": "default (3 robots, 64 rays)",
        "load_before": [round(x, 2) for x in os.getloadavg()],
        "runs": [],
    }
    for n_threads in threads:
        for n_envs in env_counts:
            result["runs"].append(measure(n_envs, n_threads, env_steps))
            if loop:
                result["runs"].append(measure(n_envs, n_threads, env_steps, loop=True))
    return result


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 16, 64, 256], help="batch sizes E")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="numba thread counts")
    parser.add_argument("--env-steps", type=int, default=4000, help="env-steps timed per setting")
    parser.add_argument("--loop", action="store_true", help="also time E separate single-env calls")
    args = parser.parse_args(argv)
    print(json.dumps(run(tuple(args.envs), tuple(args.threads), args.env_steps, args.loop), indent=1))


if __name__ == "__main__":
    main()
