"""``coopnav mrclam`` (or ``python -m coopnav_env.mrclam``): replay, score, tabulate, plot.

Examples::

    coopnav mrclam --mode landmarks --particles 500 --seed 0 --out out/mrclam
    coopnav mrclam --mode all --seeds 0 1 2 --json     # benchmark figures as JSON
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from coopnav_env.command_line import make_parser
from coopnav_env.mrclam.loader import DATA_HELP, MrclamDataset, default_data_dir, load_dataset, resolve_dataset_dir
from coopnav_env.mrclam.metrics import raw_dead_reckoning, score_all, summarize
from coopnav_env.mrclam.replay import MODES, ReplayConfig, ReplayResult, initial_poses, replay


def _rows(dataset: MrclamDataset, result: ReplayResult, seed: int) -> list[dict[str, Any]]:
    """The PF row and the two dead-reckoning reference rows of one run."""
    rows = []
    start = initial_poses(dataset)
    raw = np.stack([raw_dead_reckoning(log, start[b], result.times) for b, log in enumerate(dataset.robots)], axis=1)
    for name, estimates, covariances in (
        (result.mode, result.estimates, result.covariances),
        ("dead_reckoning", raw, None),
        ("dead_reckoning_corrected", result.dead_reckoning, None),
    ):
        scores = score_all(dataset, result.times, estimates, covariances)
        rows.append(
            {
                "mode": name,
                "seed": seed,
                "runtime_s": result.runtime_s if covariances is not None else 0.0,
                "cpu_s": result.cpu_s if covariances is not None else 0.0,
                "robots": [s.as_dict() for s in scores],
                "mean": summarize(scores),
            }
        )
    return rows


def run(
    dataset: MrclamDataset,
    modes: Sequence[str],
    seeds: Sequence[int],
    config: ReplayConfig,
    end_time_s: float | None = None,
    show_progress: bool = True,
) -> tuple[list[dict[str, Any]], dict[tuple[str, int], ReplayResult]]:
    """Replay every mode with every seed; returns JSON-ready rows and the raw results."""
    rows: list[dict[str, Any]] = []
    results: dict[tuple[str, int], ReplayResult] = {}
    for mode in modes:
        for seed in seeds:
            bar = _progress_bar(f"{mode} seed {seed}", show_progress)
            result = replay(dataset, mode, np.random.default_rng(seed), config, end_time_s, _updater(bar))
            if bar:
                bar.close()
            results[(mode, seed)] = result
            new = _rows(dataset, result, seed)
            # Dead reckoning is deterministic: one copy per seed of the first mode is enough.
            rows.extend(new if mode == modes[0] else new[:1])
    return rows, results


def _updater(bar: Any) -> Any:
    if bar is None:
        return None

    def update(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    return update


def _progress_bar(label: str, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(desc=label, unit=" steps", leave=False, file=sys.stderr)


def aggregate(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per mode: per-robot RMSE and summary figures averaged over seeds (with the seed spread)."""
    out: dict[str, dict[str, Any]] = {}
    for mode in dict.fromkeys(r["mode"] for r in rows):
        runs = [r for r in rows if r["mode"] == mode]
        per_robot = np.array([[rb["rmse_m"] for rb in r["robots"]] for r in runs])
        means = np.array([r["mean"]["rmse_m"] for r in runs])
        out[mode] = {
            "seeds": [r["seed"] for r in runs],
            "rmse_m_per_robot": per_robot.mean(axis=0).round(4).tolist(),
            "rmse_m": round(float(means.mean()), 4),
            "rmse_m_seed_std": round(float(means.std()), 4),
            "max_rmse_m": round(float(per_robot.max()), 4),
            "heading_error_rad": round(float(np.mean([r["mean"]["heading_error_rad"] for r in runs])), 4),
            "nees": round(float(np.mean([r["mean"]["nees"] for r in runs])), 2),
            "nees_median": round(float(np.mean([r["mean"]["nees_median"] for r in runs])), 2),
            "no_measurement_share": round(float(runs[0]["mean"]["no_measurement_share"]), 3),
            "runtime_s": round(float(np.mean([r["runtime_s"] for r in runs])), 2),
            "cpu_s": round(float(np.mean([r["cpu_s"] for r in runs])), 2),
        }
    return out


def format_table(summary: dict[str, dict[str, Any]]) -> str:
    """A plain-text table: one row per mode."""
    n = len(next(iter(summary.values()))["rmse_m_per_robot"])
    header = f"{'mode':<26}" + "".join(f"{'R' + str(i + 1):>7}" for i in range(n))
    header += f"{'mean':>8}{'±seed':>7}{'max':>7}{'head':>7}{'NEES':>8}{'med':>6}{'wall [s]':>9}{'cpu [s]':>8}"
    lines = [header, "-" * len(header)]
    for mode, s in summary.items():
        line = f"{mode:<26}" + "".join(f"{v:>7.3f}" for v in s["rmse_m_per_robot"])
        line += f"{s['rmse_m']:>8.3f}{s['rmse_m_seed_std']:>7.3f}{s['max_rmse_m']:>7.3f}{s['heading_error_rad']:>7.3f}"
        line += f"{s['nees']:>8.1f}{s['nees_median']:>6.1f}{s['runtime_s']:>9.2f}{s['cpu_s']:>8.2f}"
        lines.append(line)
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    parser = make_parser("mrclam", __doc__)
    parser.add_argument(
        "--data", type=Path, default=None, help=DATA_HELP
    )
    parser.add_argument("--dataset", type=int, default=6, help="dataset number 1-9 when --data holds several")
    parser.add_argument("--mode", default="all", choices=[*MODES, "all"], help="which filter mode to replay")
    parser.add_argument("--particles", type=int, default=500, help="particles per robot")
    parser.add_argument("--seed", type=int, default=0, help="filter seed")
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="several filter seeds (overrides --seed)")
    parser.add_argument("--end", type=float, default=None, help="stop after this many seconds of data")
    parser.add_argument("--out", type=Path, default=Path("out/mrclam"), help="folder for the JSON summary and figures")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON instead of the table")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    args = _parser().parse_args(argv)
    directory = resolve_dataset_dir(args.data if args.data is not None else default_data_dir(), args.dataset)
    started = time.perf_counter()
    dataset = load_dataset(directory)
    load_s = time.perf_counter() - started
    modes = list(MODES) if args.mode == "all" else [args.mode]
    seeds = args.seeds if args.seeds is not None else [args.seed]
    config = replace(ReplayConfig(), n_particles=args.particles)
    rows, results = run(dataset, modes, seeds, config, args.end, show_progress=not args.quiet)
    summary = aggregate(rows)
    report = {
        "dataset": str(directory),
        "load_s": round(load_s, 3),
        "dropped_unknown_barcodes": [r.dropped_unknown for r in dataset.robots],
        "config": asdict(config),
        "summary": summary,
        "runs": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(report, indent=1))
    if not args.no_plots:
        from coopnav_env.mrclam.plots import plot_errors, plot_trajectories

        for mode in modes:
            plot_trajectories(dataset, results[(mode, seeds[0])], args.out / f"trajectories_{mode}.png", seeds[0])
            plot_errors(dataset, results[(mode, seeds[0])], args.out / f"errors_{mode}.png", seeds[0])
    if args.json:
        print(json.dumps({"summary": summary, "load_s": report["load_s"]}, indent=1))
    else:
        print(f"{directory}  ({len(seeds)} seed(s), {args.particles} particles, load {load_s:.2f} s; RMSE [m], heading [rad])")
        print(format_table(summary))
        print(f"wrote {args.out / 'results.json'}")
    return 0
