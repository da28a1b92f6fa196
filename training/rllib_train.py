"""PPO with one shared policy for all robots on RLlib: local by default, on a Ray cluster with ``--address``.

    coopnav rllib --task tiny_loop --n-robots 2 --iterations 20 --env-runners 2 --out runs/rllib

Needs the ``rllib`` extra (``bash scripts/setup_rllib.sh``, then ``.venv-rllib/bin/python``).
Prints one line per iteration (team episode return, mean and worst-robot position error [m],
agent-steps/s, PPO loss) and writes an RLlib checkpoint plus ``model.json`` to ``--out``.
See docs/rllib.md for clusters.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import ray
from ray.rllib.algorithms.algorithm import Algorithm
from ray.tune.registry import register_env

from coopnav_env import ACTION_MODES, make_parser
from training.rllib_env import (
    ENV_NAME,
    ERROR_KEY,
    MAX_ERROR_KEY,
    SHARED_POLICY,
    TASKS,
    env_creator,
    make_parallel_env,
    ppo_config,
)


def _at_least(low: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        value = int(text)
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value

    return parse


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = make_parser("rllib", __doc__)
    p.add_argument("--task", choices=TASKS, default="tiny_loop", help="task env (coopnav_env.tasks.<task>_v0) the team trains on")
    p.add_argument("--action-mode", choices=ACTION_MODES, default="guided", help="the robots' action mode")
    p.add_argument("--n-robots", type=_at_least(1), default=2, help="robots in the team (all share one policy)")
    p.add_argument("--iterations", type=_at_least(1), default=20, help="PPO iterations (sample, then update)")
    p.add_argument("--env-runners", type=_at_least(0), default=2, help="remote env runners (0: sample in the driver)")
    p.add_argument("--envs-per-runner", type=_at_least(1), default=1, help="env copies each runner steps in one batch")
    p.add_argument("--seed", type=_at_least(0), default=0, help="seeds RLlib and the env copies (seed + 1000 * runner)")
    p.add_argument("--out", type=Path, default=Path("runs/rllib"), help="checkpoint directory (written at the end)")
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster to join, HEAD_IP:6379, with RAY_AUTH_MODE=token set (none: start a local Ray)",
    )
    p.add_argument("--batch-size", type=_at_least(1), default=4000, help="team (env) steps sampled per iteration")
    p.add_argument("--minibatch-size", type=_at_least(1), default=500, help="agent steps per SGD minibatch")
    p.add_argument("--epochs", type=_at_least(1), default=5, help="SGD passes over each batch")
    return p.parse_args(argv)


def summarize(result: dict[str, Any]) -> dict[str, float]:
    """The numbers printed per iteration; episode metrics are NaN in an iteration where no episode ended."""
    runners, learner = result.get("env_runners", {}), result.get("learners", {}).get(SHARED_POLICY, {})
    agent_steps = float(sum(runners.get("num_agent_steps_sampled", {}).values()))
    seconds = float(result.get("time_this_iter_s", math.nan))
    return {
        "iteration": float(result["training_iteration"]),
        "episodes": float(runners.get("num_episodes", 0)),
        "episode_return": float(runners.get("episode_return_mean", math.nan)),
        "position_error_m": float(runners.get(ERROR_KEY, math.nan)),
        "position_error_max_m": float(runners.get(MAX_ERROR_KEY, math.nan)),
        "agent_steps": agent_steps,
        "agent_steps_per_s": agent_steps / seconds if seconds > 0 else math.nan,  # sampling and PPO update
        "total_loss": float(learner.get("total_loss", math.nan)),
        "vf_loss": float(learner.get("vf_loss", math.nan)),
        "policy_loss": float(learner.get("policy_loss", math.nan)),
    }


def format_row(row: dict[str, float]) -> str:
    if row["episodes"] > 0:
        episodes = (
            f"return {row['episode_return']:9.2f}  error {row['position_error_m']:.3f} m "
            f"(worst robot {row['position_error_max_m']:.3f} m) over {int(row['episodes'])} episodes"
        )
    else:
        episodes = "no episode ended"
    return (
        f"iter {int(row['iteration']):4d}  {episodes}  {row['agent_steps_per_s']:6.0f} agent-steps/s  "
        f"loss {row['total_loss']:.4f}"
    )


def init_ray(address: str | None, env_runners: int) -> None:
    """Join ``address`` or start a local Ray with one CPU per env runner plus one for the driver's learner."""
    if address:
        ray.init(address=address)
    else:
        ray.init(num_cpus=env_runners + 1, include_dashboard=False)
    register_env(ENV_NAME, env_creator)


def build(args: argparse.Namespace) -> Algorithm:
    config = ppo_config(
        args.task,
        args.n_robots,
        args.seed,
        args.env_runners,
        envs_per_runner=args.envs_per_runner,
        batch_size=args.batch_size,
        minibatch_size=args.minibatch_size,
        num_epochs=args.epochs,
        action_mode=args.action_mode,
    )
    return config.build_algo()


def train(algo: Algorithm, iterations: int, log: Callable[[str], None] = print) -> list[dict[str, float]]:
    rows = []
    for _ in range(iterations):
        rows.append(summarize(algo.train()))
        log(format_row(rows[-1]))
    return rows


def save(algo: Algorithm, args: argparse.Namespace, rows: list[dict[str, float]]) -> Path:
    """The checkpoint and ``model.json`` (what it was trained on) in ``args.out``."""
    path = Path(algo.save_to_path(str(args.out.resolve())))
    meta = {
        "framework": "rllib",
        "ray_version": ray.__version__,
        "task": args.task,
        "n_robots": args.n_robots,
        "action_mode": args.action_mode,
        "seed": args.seed,
        "options": {k: v for k, v in vars(args).items() if k not in ("out", "address")},
        "policy": SHARED_POLICY,
        "env": env_class(args.task, args.n_robots),  # whose reward it learned
        "last_iteration": {k: (v if math.isfinite(v) else None) for k, v in rows[-1].items()},
    }
    (path / "model.json").write_text(json.dumps(meta, indent=2, allow_nan=False) + "\n")
    return path


def env_class(task: str, n_robots: int) -> str:
    env = make_parallel_env(task, n_robots, seed=0)
    return f"{type(env).__module__}.{type(env).__qualname__}"


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    init_ray(args.address, args.env_runners)
    try:
        algo = build(args)
        rows = train(algo, args.iterations)
        print(f"checkpoint: {save(algo, args, rows)}")
        algo.stop()
    finally:
        ray.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
