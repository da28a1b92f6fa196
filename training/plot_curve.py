"""Learning curve from a run's tensorboard logs.

    python -m training.plot_curve runs/short_loop_convoy2 docs/figures/learning_curve_short_loop.png

Plots ``rollout/ep_rew_mean`` (mean episode return per robot slot over the last
100 episodes, as logged by SB3's VecMonitor) and ``rollout/ep_len_mean`` against
agent-steps, and prints a JSON summary.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def load_scalars(run_dir: Path, tag: str) -> tuple[list[int], list[float]]:
    """Steps and values of ``tag`` over every event file under ``run_dir``."""
    points: dict[int, float] = {}
    for events in sorted(run_dir.rglob("events.out.tfevents.*")):
        accumulator = EventAccumulator(str(events))
        accumulator.Reload()
        if tag in accumulator.Tags().get("scalars", []):
            points.update({e.step: e.value for e in accumulator.Scalars(tag)})
    steps = sorted(points)
    return steps, [points[s] for s in steps]


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    run_dir, out = Path(args[0]), Path(args[1])
    steps, returns = load_scalars(run_dir, "rollout/ep_rew_mean")
    len_steps, lengths = load_scalars(run_dir, "rollout/ep_len_mean")
    if not steps:
        raise SystemExit(f"no rollout/ep_rew_mean scalars under {run_dir}")
    fig, (ax_r, ax_l) = plt.subplots(1, 2, figsize=(10, 3.6))
    ax_r.plot(steps, returns)
    ax_r.set(xlabel="agent-steps", ylabel="episode return per robot", title=f"PPO: {run_dir.name}")
    ax_l.plot(len_steps, lengths, color="tab:orange")
    ax_l.set(xlabel="agent-steps", ylabel="episode length [steps]", title="episode length (loop closed earlier = shorter)")
    for ax in (ax_r, ax_l):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    k = max(len(returns) // 10, 1)
    summary = {
        "points": len(steps),
        "first_steps": steps[0],
        "last_steps": steps[-1],
        "return_first_10pct": sum(returns[:k]) / k,
        "return_last_10pct": sum(returns[-k:]) / k,
        "return_best": max(returns),
        "ep_len_first": lengths[0] if lengths else None,
        "ep_len_last": lengths[-1] if lengths else None,
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
