"""``coopnav``: one command for every job of the project.

``coopnav --help`` lists the subcommands and ``coopnav <subcommand> --help`` each one's
options with their defaults. A subcommand's module is imported only when it runs, so
``coopnav demo`` works without the training extras.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence

from coopnav_env import make_parser

# subcommand -> (module with main(argv), one-line summary)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("baselines.demo", "a seeded episode of a scripted strategy, error table, a PNG"),
    "experiments": ("baselines.experiments", "the paper's experiments and findings"),
    "train": ("training.train", "PPO on a task env (train extra)"),
    "rllib": ("training.rllib_train", "PPO with RLlib, locally or on a Ray cluster (rllib extra)"),
    "arena": ("training.arena", "learned and scripted policies on held-out seeds"),
    "record": ("training.record", "one episode of any policy to mp4 / gif (video extra)"),
    "bench": ("coopnav_env.benchmark", "env throughput, JSON"),
    "train-bench": ("training.benchmark", "PPO throughput, JSON (train extra)"),
    "plot-curve": ("training.plot_curve", "learning curve of training runs"),
    "mrclam": ("coopnav_env.mrclam.cli", "the filter on the UTIAS MRCLAM dataset"),
    "mrclam-kidnap": ("coopnav_env.mrclam.kidnap", "a kidnapped-robot recovery episode on MRCLAM"),
    "mrclam-calibrate": ("coopnav_env.mrclam.calibration", "2-fold cross-validation of the MRCLAM calibration"),
}


def _entry(subcommand: str) -> Callable[[list[str]], object]:
    module = importlib.import_module(SUBCOMMANDS[subcommand][0])
    return module.main  # type: ignore[no-any-return]


def main(argv: Sequence[str] | None = None) -> int:
    """Dispatch ``coopnav <subcommand> [options]``; returns the subcommand's exit status."""
    parser = make_parser(None, __doc__)
    commands = parser.add_subparsers(dest="subcommand", metavar="subcommand", required=True)
    for name, (_, summary) in SUBCOMMANDS.items():
        commands.add_parser(name, help=summary, add_help=False)
    args, rest = parser.parse_known_args(argv)
    if rest and not args.subcommand:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    status = _entry(args.subcommand)(list(rest))
    return status if isinstance(status, int) else 0


if __name__ == "__main__":
    sys.exit(main())
