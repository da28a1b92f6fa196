"""Learning curve of one or more consecutive runs (a run may continue another's checkpoint).

    coopnav plot-curve docs/figures/learning_curve_short_loop.png \\
        runs/short_loop_convoy3:0 runs/short_loop_convoy3_err1:300000 --eval-episodes 3

Each ``RUN:OFFSET`` adds ``OFFSET`` agent-steps to that run's x axis. Panels:
the training return ``rollout/ep_rew_mean`` (VecMonitor, last 100 episodes;
runs with a shaped training reward are on their own scale), the episode length,
the team mean position error of the training episodes (``team/mean_error_m``, one
point per team episode; runs without it leave the panel empty), and, with
``--eval-episodes``, every checkpoint scored in the arena with the competition
reward on held-out seeds (team mean error, and the return on a second axis).
Prints a JSON summary.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from coopnav_env import make_parser, stats
from training.arena import evaluate
from training.policies import SB3Controller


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


def checkpoint_scores(run_dir: Path, offset: int, meta: dict, episodes: int, first_seed: int) -> list[tuple[int, float, float]]:
    """(agent-steps, mean error [m], return) of each checkpoint on held-out seeds."""
    out = []
    for path in sorted((run_dir / "checkpoints").glob("ppo_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1])):
        controller = SB3Controller(path, name=path.stem, meta=meta)
        entry = evaluate([controller], [meta["scenario"]], list(range(first_seed, first_seed + episodes)))[0]
        error = stats.summarize([e["mean_error_m"] for e in entry.episodes]).mean
        ret = stats.summarize([e["return"] for e in entry.episodes]).mean
        out.append((offset + int(path.stem.split("_")[1]), error, ret))
    return out


def _ends(values: list[float]) -> list[float] | None:
    """Means of the first and the last 10 % of ``values`` (None when empty)."""
    if not values:
        return None
    k = max(len(values) // 10, 1)
    return [round(sum(values[:k]) / k, 4), round(sum(values[-k:]) / k, 4)]


def main(argv: list[str] | None = None) -> None:
    parser = make_parser("plot-curve", __doc__)
    parser.add_argument("out", type=Path, help="output PNG (a JSON summary is written beside it)")
    parser.add_argument("runs", nargs="+", help="RUN_DIR[:OFFSET]")
    parser.add_argument("--eval-episodes", type=int, default=0, help="held-out episodes per checkpoint (0: training curve only)")
    parser.add_argument("--first-seed", type=int, default=100_000, help="first held-out evaluation seed")
    parser.add_argument("--meta", type=Path, default=None, help="model.json giving scenario/team/mode (default: the last run's)")
    args = parser.parse_args(argv)
    panels = 4 if args.eval_episodes else 3
    fig, axes = plt.subplots(1, panels, figsize=(5 * panels, 3.6))
    summary: dict[str, object] = {}
    scores: list[tuple[int, float, float]] = []
    meta_path = args.meta
    for spec in args.runs:
        run, _, offset_text = spec.partition(":")
        run_dir, offset = Path(run), int(offset_text or 0)
        steps, returns = load_scalars(run_dir, "rollout/ep_rew_mean")
        len_steps, lengths = load_scalars(run_dir, "rollout/ep_len_mean")
        axes[0].plot([s + offset for s in steps], returns, label=run_dir.name)
        axes[1].plot([s + offset for s in len_steps], lengths, label=run_dir.name)
        error_steps, errors = load_scalars(run_dir, "team/mean_error_m")
        axes[2].plot([s + offset for s in error_steps], errors, ".", markersize=2, alpha=0.5, label=run_dir.name)
        k = max(len(returns) // 10, 1)
        summary[run_dir.name] = {
            "steps": [offset + steps[0], offset + steps[-1]] if steps else None,
            "train_return_first_10pct": sum(returns[:k]) / k if returns else None,
            "train_return_last_10pct": sum(returns[-k:]) / k if returns else None,
            "ep_len_first_last": [lengths[0], lengths[-1]] if lengths else None,
            "train_error_m_first_last_10pct": _ends(errors),
        }
        if (run_dir / "model.json").exists():
            meta_path = meta_path or run_dir / "model.json"
        if args.eval_episodes:
            meta_file = args.meta or (run_dir / "model.json" if (run_dir / "model.json").exists() else meta_path)
            if meta_file is None:
                raise SystemExit(f"no model.json for {run_dir}; pass --meta")
            meta = json.loads(Path(meta_file).read_text())
            scores += checkpoint_scores(run_dir, offset, meta, args.eval_episodes, args.first_seed)
    axes[0].set(xlabel="agent-steps", ylabel="training return per robot", title="training return (own reward scale per run)")
    axes[1].set(xlabel="agent-steps", ylabel="episode length [steps]", title="episode length")
    axes[2].set(xlabel="agent-steps", ylabel="team mean error [m]", title="training episodes: team mean error")
    if scores:
        scores.sort()
        ax = axes[3]
        ax.plot([s[0] for s in scores], [s[1] for s in scores], "o-", color="tab:red")
        title = f"checkpoints: {args.eval_episodes} validation seeds from {args.first_seed}"
        ax.set(xlabel="agent-steps", ylabel="team mean error [m]", title=title)
        twin = ax.twinx()  # the competition return of the same checkpoints
        twin.plot([s[0] for s in scores], [s[2] for s in scores], "s--", color="tab:blue", alpha=0.7)
        twin.set_ylabel("competition return per robot", color="tab:blue")
        summary["checkpoints"] = [{"steps": s, "mean_error_m": round(e, 4), "return": round(r, 2)} for s, e, r in scores]
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
