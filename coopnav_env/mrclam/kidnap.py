"""A recovery episode: teleport one robot's belief mid-run and watch the landmark-only filter find it again.

``python -m coopnav_env.mrclam.kidnap --out docs/figures`` replays the landmark
mode with and without recovery (``ReplayConfig.injection``), prints the error
before, just after and 20-60 s after the kidnap, and draws
``mrclam_recovery.png``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from coopnav_env.command_line import make_parser
from coopnav_env.mrclam.loader import DATA_HELP, MrclamDataset, default_data_dir, load_dataset, resolve_dataset_dir
from coopnav_env.mrclam.metrics import groundtruth_at
from coopnav_env.mrclam.replay import Kidnap, ReplayConfig, ReplayResult, replay

DEFAULT_KIDNAP = Kidnap(time_s=300.0, robot=2, offset=(1.5, -1.0, 1.0))


def error_after(dataset: MrclamDataset, result: ReplayResult, kidnap: Kidnap, start_s: float, end_s: float) -> float:
    """Mean position error [m] of the kidnapped robot over ``[kidnap + start, kidnap + end)`` [s]."""
    truth, valid = groundtruth_at(dataset.robots[kidnap.robot], result.times)
    window = valid & (result.times >= kidnap.time_s + start_s) & (result.times < kidnap.time_s + end_s)
    return float(np.mean(np.hypot(*(result.estimates[window, kidnap.robot, :2] - truth[window, :2]).T)))


def episode(
    dataset: MrclamDataset, kidnap: Kidnap, seed: int = 0, n_particles: int = 500, length_s: float = 90.0
) -> dict[str, ReplayResult]:
    """The landmark-only replay up to ``kidnap + length_s``, with and without recovery."""
    out = {}
    for label, injection in (("with recovery", True), ("without recovery", False)):
        config = replace(ReplayConfig(n_particles=n_particles), injection=injection)
        out[label] = replay(dataset, "landmarks", np.random.default_rng(seed), config, kidnap.time_s + length_s, kidnap=kidnap)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; prints the errors as JSON and writes the figure."""
    parser = make_parser("mrclam-kidnap", __doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=None, help=DATA_HELP)
    parser.add_argument("--dataset", type=int, default=6, help="dataset number when --data holds several")
    parser.add_argument("--seed", type=int, default=0, help="filter seed")
    parser.add_argument("--particles", type=int, default=500, help="particles per robot")
    parser.add_argument("--out", type=Path, default=Path("out/mrclam"), help="folder for the figure")
    args = parser.parse_args(argv)
    dataset = load_dataset(resolve_dataset_dir(args.data if args.data is not None else default_data_dir(), args.dataset))
    results = episode(dataset, DEFAULT_KIDNAP, args.seed, args.particles)
    windows = {"before (-20..0 s)": (-20.0, 0.0), "0..5 s": (0.0, 5.0), "5..20 s": (5.0, 20.0), "20..60 s": (20.0, 60.0)}
    table = {
        label: {name: round(error_after(dataset, r, DEFAULT_KIDNAP, *w), 3) for name, w in windows.items()}
        | {"injected": int(r.injected[DEFAULT_KIDNAP.robot]), "gated": int(r.gated[DEFAULT_KIDNAP.robot])}
        for label, r in results.items()
    }
    print(json.dumps(table, indent=1))
    from coopnav_env.mrclam.plots import plot_recovery

    args.out.mkdir(parents=True, exist_ok=True)
    plot_recovery(dataset, results, DEFAULT_KIDNAP.robot, DEFAULT_KIDNAP.time_s, args.out / "mrclam_recovery.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
