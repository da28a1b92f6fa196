"""Throughput benchmark: prints JSON with env steps/s.

``python -m coopnav_env.benchmark`` measures the default configuration (3 robots,
1024 particles, 64 rays), sweeps particles (256, 1024, 4096) and robots
(1, 2, 3, 4, 8), the batched env (``coopnav_env.vector_env``) for E = 1, 16, 64, 256
at the default configuration and at 256 particles with its memory per env, the same points
split across ``--workers`` processes (``vector_env(E, workers=W)``, wall time), and,
when ``mpe2`` is installed (the ``bench`` extra), MPE2 simple_spread with random
actions in the same run. Actions are pre-drawn so their sampling is not timed;
times are this process's CPU time, and the load average is reported beside them.

``--pairs K`` (default 5) times issue 10's three target figures K more times, each between two
MPE2 runs, and reports their ratios to MPE2 paired in time, with a 95 % interval and whether
each target is met (:func:`paired_ratios`): the ratios to MPE2's first and last figures alone
move with the host's drift during the run.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import coopnav_env
from coopnav_env.command_line import make_parser
from coopnav_env.stats import summarize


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


def vector_env_steps_per_second(n_envs: int, env_steps: int, seed: int = 0, **config: Any) -> float:
    """Env-steps/s (E x steps per CPU second) of ``vector_env(n_envs, **config)`` under random actions.

    ``env_steps`` is the total over all envs (at least 3 batched steps); 3 warm-up steps are not timed.
    """
    return vector_env_timing(n_envs, env_steps, seed, **config)[0]


def vector_env_timing(n_envs: int, env_steps: int, seed: int = 0, workers: int = 1, **config: Any) -> tuple[float, float]:
    """:func:`vector_env_steps_per_second` by CPU time and by wall time, from one run.

    CPU time adds up every thread's time (numba's threaded kernels, and their workers' spinning
    while they wait for work): it measures cost, wall time measures throughput. With ``workers`` > 1
    the envs step in worker processes, whose time this process's CPU clock does not see: only the
    wall figure means anything then.
    """
    env = coopnav_env.vector_env(n_envs, workers=workers, **config)
    env.reset(seed=seed)
    steps = max(3, env_steps // n_envs)
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, n_envs, env.n_agents, 2))
    for k in range(3):
        env.step(actions[k])
    start, wall_start = time.process_time(), time.perf_counter()
    for k in range(steps):
        env.step(actions[k])
    cpu, wall = time.process_time() - start, time.perf_counter() - wall_start
    env.close()
    return steps * n_envs / cpu, steps * n_envs / wall


def _rss_mb() -> float:
    """Resident set size of this process [MB] (Linux /proc; 0 elsewhere)."""
    statm = Path("/proc/self/statm")
    if not statm.exists():
        return 0.0
    return int(statm.read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def memory_per_env_mb(n_envs: int = 64, **config: Any) -> float:
    """RSS growth [MB] per env while building, resetting and stepping ``vector_env(n_envs)`` (default config).

    Measured in a fresh interpreter: in this process, memory freed by earlier figures would be reused.
    """
    if config:
        raise ValueError("memory_per_env_mb measures the default configuration only")
    code = (
        "import numpy as np, coopnav_env\n"
        "from coopnav_env.benchmark import _rss_mb\n"
        "coopnav_env.vector_env(1).reset(seed=1)\n"  # imports and kernels loaded before the baseline
        f"before = _rss_mb()\nenv = coopnav_env.vector_env({n_envs})\nenv.reset(seed=0)\n"
        f"env.step(np.zeros(({n_envs}, env.n_agents, 2)))\nprint((_rss_mb() - before) / {n_envs})"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(done.stdout.strip().splitlines()[-1])


def sharded(env_steps: int, n_envs: tuple[int, ...], workers: int) -> dict[str, Any]:
    """Wall-time env-steps/s of ``vector_env(E, workers=workers)`` per E >= workers, at the default config and 256 particles."""
    sizes = [e for e in n_envs if e >= workers]
    return {
        "workers": workers,
        "clock": "wall time (the envs step in worker processes)",
        "default_config": {str(e): round(vector_env_timing(e, env_steps, workers=workers)[1], 1) for e in sizes},
        "particles_256": {str(e): round(vector_env_timing(e, env_steps, workers=workers, filter={"n_particles": 256})[1], 1)
                          for e in sizes},
    }


def batched(env_steps: int, n_envs: tuple[int, ...] = (1, 16, 64, 256), workers: int = 1) -> dict[str, Any]:
    """The batched env's env-steps/s per E at the default config and at 256 particles (CPU and wall time), memory per env.

    ``workers`` > 1 adds the same points split across that many processes (``"sharded"``, wall time).
    """
    default = {str(e): vector_env_timing(e, env_steps) for e in n_envs}
    small = {str(e): vector_env_timing(e, env_steps, filter={"n_particles": 256}) for e in n_envs}
    extra = {"sharded": sharded(env_steps, n_envs, workers)} if workers > 1 else {}
    return {
        "env_steps_per_point": env_steps,
        "default_config": {e: round(cpu, 1) for e, (cpu, _) in default.items()},
        "particles_256": {e: round(cpu, 1) for e, (cpu, _) in small.items()},
        "wall": {
            "default_config": {e: round(wall, 1) for e, (_, wall) in default.items()},
            "particles_256": {e: round(wall, 1) for e, (_, wall) in small.items()},
        },
        "memory_per_env_mb_at_64": round(memory_per_env_mb(64), 2),
        **extra,
    }


def mpe2_simple_spread() -> tuple[Any, str] | None:
    """MPE2's simple_spread module and its name (``simple_spread_v3``, the issue's reference, else v4), or None without mpe2.

    mpe2 1.2 replaced ``simple_spread_v3`` by ``simple_spread_v4`` (about 15 % slower here): the
    name goes into the JSON, so a ratio is never read against the wrong reference.
    """
    import importlib

    for name in ("simple_spread_v3", "simple_spread_v4"):
        try:
            return importlib.import_module(f"mpe2.{name}"), name
        except ImportError:
            continue
    return None


def mpe2_steps_per_second(steps: int, seed: int = 0) -> float | None:
    """Steps/s of MPE2 simple_spread (3 agents, continuous) or None without mpe2."""
    found = mpe2_simple_spread()
    if found is None:
        return None
    env = found[0].parallel_env(continuous_actions=True, max_cycles=steps + 1)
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


TARGETS = {"single_env_default_config": 0.5, "batched_default_config": 1.5, "batched_256_particles": 4.0}
"""Issue 10's targets: each figure of :func:`paired_ratios` as a multiple of MPE2's single-env steps/s."""


def paired_ratios(pairs: int, steps: int, vector_steps: int, n_envs: int, workers: int) -> dict[str, Any]:
    """Each target figure against MPE2 measured just before and just after it, ``pairs`` times in turn.

    A shared machine's speed drifts by tens of percent within a run, so a ratio to an MPE2 figure taken minutes
    away measures the drift as much as the envs. Here every figure is divided by the mean of the MPE2 runs on
    either side of it, and the pairs' ratios are summarized on the log scale: their geometric mean with a 95 %
    Student t interval (:func:`coopnav_env.stats.summarize`), the median beside it. A target counts as met only
    when the interval's lower end clears it, and as missed only when its upper end is below it.

    The figures: the single env at the default config (CPU time, as MPE2's), and ``vector_env(n_envs,
    workers=workers)`` at the default config and at 256 particles (wall time: the envs step in the workers).
    """
    if pairs < 2:
        raise ValueError(f"pairs must be >= 2 for an interval, got {pairs}")
    figures = {
        "single_env_default_config": lambda: env_steps_per_second(steps),
        "batched_default_config": lambda: vector_env_timing(n_envs, vector_steps, workers=workers)[1],
        "batched_256_particles": lambda: vector_env_timing(n_envs, vector_steps, workers=workers,
                                                           filter={"n_particles": 256})[1],
    }
    before = mpe2_steps_per_second(steps)
    if before is None:
        return {}
    ratios: dict[str, list[float]] = {name: [] for name in figures}
    for _ in range(pairs):
        for name, measure in figures.items():
            ours = measure()
            after = mpe2_steps_per_second(steps)
            assert after is not None
            ratios[name].append(ours / (0.5 * (before + after)))
            before = after
    result: dict[str, Any] = {"n_envs": n_envs, "workers": workers, "pairs": pairs}
    for name, values in ratios.items():
        logs = summarize(np.log(values))
        low, high, target = math.exp(logs.ci_low), math.exp(logs.ci_high), TARGETS[name]
        met = "yes" if low >= target else ("no" if high < target else "undecided (the target is inside the interval)")
        result[name] = {"ratios": [round(r, 3) for r in values], "geometric_mean": round(math.exp(logs.mean), 3),
                        "ci_low": round(low, 3), "ci_high": round(high, 3), "median": round(float(np.median(values)), 3),
                        "target": target, "met": met}
    return result


def run(steps: int, sweep_steps: int, vector_steps: int = 2000, n_envs: tuple[int, ...] = (1, 16, 64, 256),
        workers: int = 1, pairs: int = 0) -> dict[str, Any]:
    """All figures of the benchmark as a dict."""
    load_before = os.getloadavg()
    mpe2_first = mpe2_steps_per_second(steps)
    default = env_steps_per_second(steps)
    result: dict[str, Any] = {
        "machine": {"python": platform.python_version(), "processor": platform.machine(), "cpus": os.cpu_count()},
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
        "batched": batched(vector_steps, n_envs, workers),
    }
    mpe2_last = mpe2_steps_per_second(steps)
    if mpe2_first is not None and mpe2_last is not None:
        mpe2 = 0.5 * (mpe2_first + mpe2_last)  # measured first and last: the load drifts during the run
        from importlib.metadata import version

        found = mpe2_simple_spread()
        assert found is not None
        result["mpe2_simple_spread_steps_per_s"] = {"first": round(mpe2_first, 1), "last": round(mpe2_last, 1),
                                                    "env": found[1], "mpe2_version": version("mpe2")}
        result["ratio_to_mpe2"] = round(default / mpe2, 3)
        for section in (result["batched"], result["batched"].get("sharded")):
            if section is not None:
                section["ratio_to_mpe2"] = {name: {e: round(v / mpe2, 3) for e, v in section[name].items()}
                                            for name in ("default_config", "particles_256")}
    if pairs:
        paired_envs = 64 if 64 in n_envs else max(n_envs)
        result["paired_ratio_to_mpe2"] = paired_ratios(pairs, steps, vector_steps, paired_envs, workers)
    result["load_average_1_5_15_min"] = {"before": [round(x, 2) for x in load_before],
                                         "after": [round(x, 2) for x in os.getloadavg()]}
    return result


def plot_throughput(result: dict[str, Any], path: str) -> None:
    """Env-steps/s against E (log-log) for both batched configurations (CPU and wall time), MPE2's single env as a line."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name, label in (("default_config", "coopnav, 1024 particles"), ("particles_256", "coopnav, 256 particles")):
        figures = result["batched"][name]
        line = ax.plot([int(e) for e in figures], list(figures.values()), marker="o", label=f"{label} (CPU time)")[0]
        wall = result["batched"].get("wall", {}).get(name)
        if wall:
            ax.plot([int(e) for e in wall], list(wall.values()), marker="s", linestyle=":", color=line.get_color(),
                    label=f"{label} (wall time)")  # fmt: skip
        split = result["batched"].get("sharded", {}).get(name)
        if split:
            workers = result["batched"]["sharded"]["workers"]
            ax.plot([int(e) for e in split], list(split.values()), marker="^", linestyle="-.", color=line.get_color(),
                    label=f"{label}, {workers} worker processes (wall time)")  # fmt: skip
    mpe2 = result.get("mpe2_simple_spread_steps_per_s")
    if mpe2:
        ax.axhline(0.5 * (mpe2["first"] + mpe2["last"]), color="grey", linestyle="--", label="MPE2 simple_spread, 1 env")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("envs per batch E")
    ax.set_ylabel("env-steps / s")
    load = result["load_average_1_5_15_min"]["before"][0]
    ax.set_title(f"vector_env throughput (3 robots, 64 rays; load {load:.1f} on {os.cpu_count()} cores)", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = make_parser("bench", __doc__)
    parser.add_argument("--steps", type=int, default=3000, help="steps for the default configuration")
    parser.add_argument("--sweep-steps", type=int, default=1000, help="steps for each sweep point")
    parser.add_argument("--vector-steps", type=int, default=2000, help="env-steps (all envs) per batched point")
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 16, 64, 256], help="batch sizes E")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                        help="also time the batched points split across this many processes (1: not)")
    parser.add_argument("--pairs", type=int, default=5,
                        help="time each target figure this many times between MPE2 runs (paired ratios; 0: not)")
    parser.add_argument("--plot", default=None, help="write the env-steps/s against E plot here (matplotlib)")
    args = parser.parse_args(argv)
    if args.pairs == 1 or args.pairs < 0:
        parser.error(f"--pairs must be 0 or >= 2 (an interval needs two pairs), got {args.pairs}")
    result = run(args.steps, args.sweep_steps, args.vector_steps, tuple(args.envs), args.workers, args.pairs)
    print(json.dumps(result, indent=2))
    if args.plot:
        plot_throughput(result, args.plot)


if __name__ == "__main__":
    main()
