"""What a team does in one episode: trajectories, speeds and errors of every robot, one PNG.

    python -m training.plot_episode --scenario short_loop --policy models/short_loop_guided3/model.zip \\
        --compare route_follower@convoy:3 --seed 100000 --out docs/arena/short_loop/episode.png

Policies are named as in the arena (a ``model.zip``, ``route_follower@convoy:3``,
``scripted:<name>``). Left: the reference path, the beacon's range, obstacles and each
robot's true (solid) and estimated (dotted) trajectory; middle: each robot's speed [m/s]
from its true poses; right: its position error [m]. ``--compare`` adds a second policy's
team mean error on the same seed to the right panel. Prints the episode's metrics as JSON.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from coopnav_env import SCENARIOS, get_scenario, make_parser, run_episode
from training.arena import task_for, trace_metrics
from training.policies import make_controller


def _episode(scenario: str, policy: str, seed: int) -> tuple[Any, Any]:
    controller = make_controller(policy)
    task = task_for(controller, scenario)
    if task is None:
        raise ValueError(f"policy {policy!r} does not play on {scenario!r}")
    return task, run_episode(task, controller, seed)


def main(argv: list[str] | None = None) -> None:
    parser = make_parser("plot-episode", __doc__)
    parser.add_argument("--scenario", default="short_loop", choices=sorted(SCENARIOS))
    parser.add_argument("--policy", required=True, help="a model.zip or an arena policy spec")
    parser.add_argument("--compare", default=None, help="a second policy: its team mean error on the same seed")
    parser.add_argument("--seed", type=int, default=100_000)
    parser.add_argument("--out", type=Path, required=True, help="output PNG")
    args = parser.parse_args(argv)
    task, trace = _episode(args.scenario, args.policy, args.seed)
    true, est, err = np.asarray(trace.true_poses), np.asarray(trace.estimates), np.asarray(trace.errors)
    t = np.arange(1, len(err) + 1) * trace.dt_s
    speed = np.hypot(*np.diff(true[:, :, :2], axis=0).transpose(2, 0, 1)) / trace.dt_s  # (T-1, N) [m/s]
    world = get_scenario(args.scenario)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
    ax = axes[0]
    for path in world.paths.values():
        ax.plot(*path.points.T, color="0.7", lw=6, alpha=0.4)
    ax.add_patch(plt.Circle(world.beacon_xy, world.beacon_range_m, color="gold", alpha=0.15))
    ax.plot(*world.beacon_xy, "k*", markersize=12, label="beacon (range shaded)")
    for obstacle in trace.obstacles:
        if hasattr(obstacle, "radius_m"):
            ax.add_patch(plt.Circle(obstacle.center_m, obstacle.radius_m, color="0.3"))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i in range(true.shape[1]):
        ax.plot(true[:, i, 0], true[:, i, 1], color=colors[i], lw=1.2, label=f"robot {i} true")
        ax.plot(est[:, i, 0], est[:, i, 1], ":", color=colors[i], lw=1.0)
        axes[1].plot(t[1:], speed[:, i], color=colors[i], lw=0.8, label=f"robot {i}")
        axes[2].plot(t, err[:, i], color=colors[i], lw=0.8, label=f"robot {i}")
    points = np.concatenate([p.points for p in world.paths.values()])
    low, high = points.min(axis=0) - 3.0, points.max(axis=0) + 3.0
    low, high = np.minimum(low, np.asarray(world.beacon_xy) - 2), np.maximum(high, np.asarray(world.beacon_xy) + 2)
    ax.set(xlim=(low[0], high[0]), ylim=(low[1], high[1]), aspect="equal", xlabel="x [m]", ylabel="y [m]",
           title=f"{args.scenario}, seed {args.seed}: true (solid), estimated (dotted)")
    ax.legend(fontsize=7, loc="upper left")
    axes[1].set(xlabel="time [s]", ylabel="speed [m/s]", title="speed of each robot")
    metrics = trace_metrics(task, trace)
    summary: dict[str, Any] = {"policy": args.policy, "seed": args.seed, **{k: round(v, 4) if isinstance(v, float) else v
                                                                            for k, v in metrics.items()}}
    if args.compare:
        _, other = _episode(args.scenario, args.compare, args.seed)
        other_err = np.asarray(other.errors).mean(axis=1)
        axes[2].plot(np.arange(1, len(other_err) + 1) * other.dt_s, other_err, "k--", lw=1.2, label=f"{args.compare} (team mean)")
        summary["compare"] = {"policy": args.compare, "mean_error_m": round(float(other_err.mean()), 4),
                              "steps": len(other_err)}
    axes[2].plot(t, err.mean(axis=1), "k-", lw=1.5, label="team mean")
    axes[2].set(xlabel="time [s]", ylabel="position error [m]", title="position error")
    for panel in axes[1:]:
        panel.grid(alpha=0.3)
        panel.legend(fontsize=7)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
