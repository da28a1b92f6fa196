"""Calibration of the replay's motion and sensor model from ground truth, and its 2-fold cross-validation.

:func:`fit_calibration` measures, on one time span of a dataset, the physical
quantities :class:`~coopnav_env.mrclam.replay.ReplayConfig` is built from:

- odometry latency: the lag at which the integrated commanded yaw rate best
  matches the Vicon heading change over 2 s windows;
- speed and turn scales: least-squares ratio of Vicon distance and heading change
  to the integrated commands over those windows (after the lag);
- range scale: median ratio of the measured range to the true depth along the
  optical axis (``distance * cos(bearing)``, what the camera measures);
- range noise: robust (MAD) std of the errors of the corrected ranges in range bins,
  fitted as ``sqrt(a^2 + (b r)^2)``; bearing noise: robust std of bearing errors.

The config then applies the rules of ``docs/real-data.md`` to them (rounding, and
the inflation for frame-to-frame correlation), not a search against RMSE.
:func:`cross_validate` fits on one half of the run and scores on the other, both ways.

``python -m coopnav_env.mrclam.calibration --data DIR`` prints the table of the docs.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from coopnav_env.command_line import make_parser
from coopnav_env.filter.kinematics import FloatArray, wrap_angle
from coopnav_env.mrclam.loader import DATA_HELP, MrclamDataset, default_data_dir, load_dataset, resolve_dataset_dir
from coopnav_env.mrclam.metrics import groundtruth_at, score_all
from coopnav_env.mrclam.replay import ReplayConfig, replay
from coopnav_env.mrclam.schedule import OdometryIntegral

RANGE_INFLATION = 2.5  # consecutive frames' range errors correlate at ~0.95: the per-frame std is inflated
BEARING_INFLATION = 3.0  # frame correlation ~0.64 (x2) plus timestamp jitter while turning
WINDOW_S = 2.0


def _robust_std(values: FloatArray) -> float:
    return float(1.4826 * np.median(np.abs(values - np.median(values))))


def _odometry_fit(dataset: MrclamDataset, span: tuple[float, float]) -> dict[str, float]:
    starts = np.arange(span[0], span[1] - WINDOW_S, WINDOW_S)
    ends = starts + WINDOW_S
    best: dict[str, float] = {}
    for delay in np.arange(0.0, 0.51, 0.05):
        odometry = OdometryIntegral(dataset, float(delay), 1.0, 1.0)
        turn_gt, turn_cmd, dist_gt, dist_cmd = [], [], [], []
        for b, log in enumerate(dataset.robots):
            first, valid_a = groundtruth_at(log, starts)
            last, valid_b = groundtruth_at(log, ends)
            ok = valid_a & valid_b
            command = odometry.at(b, ends) - odometry.at(b, starts)
            turn_gt.append(wrap_angle(last[ok, 2] - first[ok, 2]))
            turn_cmd.append(command[ok, 1])
            dist_gt.append(np.hypot(*(last[ok, :2] - first[ok, :2]).T))
            dist_cmd.append(np.abs(command[ok, 0]))
        tg, tc, dg, dc = (np.concatenate(x) for x in (turn_gt, turn_cmd, dist_gt, dist_cmd))
        scale = float(tg @ tc / (tc @ tc))
        residual = float(np.mean((tg - scale * tc) ** 2))
        if not best or residual < best["residual"]:
            # Chord over 2 s slightly undercounts a turning path; the turn scale is the robust figure.
            best = {"residual": residual, "delay_s": float(delay), "turn_scale": scale, "speed_scale": float(dg @ dc / (dc @ dc))}
    return best


def _sensor_fit(dataset: MrclamDataset, span: tuple[float, float]) -> dict[str, float]:
    depth_ratio: list[FloatArray] = []
    range_err: list[tuple[FloatArray, FloatArray]] = []
    ranges: list[FloatArray] = []
    valids: list[np.ndarray] = []
    bearing_err: list[FloatArray] = []
    for log in dataset.robots:
        rows = (log.meas_subject >= 6) & (log.meas_time >= span[0]) & (log.meas_time < span[1])
        truth, valid = groundtruth_at(log, log.meas_time[rows])
        index = np.searchsorted(dataset.landmark_subjects, log.meas_subject[rows])
        delta = dataset.landmark_xy[index] - truth[:, :2]
        true_range = np.hypot(*delta.T)
        true_bearing = wrap_angle(np.arctan2(delta[:, 1], delta[:, 0]) - truth[:, 2])
        # Measured range against the true depth along the optical axis (ReplayConfig.range_is_depth).
        depth_ratio.append((log.meas_range[rows] / (true_range * np.cos(log.meas_bearing[rows])))[valid])
        range_err.append((log.meas_range[rows] / np.cos(log.meas_bearing[rows]), true_range))
        ranges.append(true_range[valid])
        valids.append(valid)
        bearing_err.append(wrap_angle(log.meas_bearing[rows] - true_bearing)[valid])
    scale = float(np.median(np.concatenate(depth_ratio)))
    err = np.concatenate([(measured / scale - truth)[valid] for (measured, truth), valid in zip(range_err, valids, strict=True)])
    r, berr = np.concatenate(ranges), np.concatenate(bearing_err)
    edges = np.arange(0.5, 6.5, 1.0)
    centers, stds = [], []
    for lo, hi in itertools.pairwise(edges):
        inside = (r >= lo) & (r < hi)
        if inside.sum() > 30:
            centers.append(r[inside].mean())
            stds.append(_robust_std(err[inside]))
    # sigma^2 = a^2 + b^2 r^2 is linear in (a^2, b^2): least squares, clipped at zero.
    design = np.column_stack([np.ones(len(centers)), np.square(centers)])
    coeffs = np.maximum(np.linalg.lstsq(design, np.square(stds), rcond=None)[0], 0.0)
    return {
        "range_scale": scale,
        "range_sigma_m": float(np.sqrt(coeffs[0])),
        "range_sigma_per_m": float(np.sqrt(coeffs[1])),
        "bearing_sigma_rad": _robust_std(berr),
        "outlier_share": float(np.mean(np.abs(err) > 0.5)),
    }


def fit_calibration(dataset: MrclamDataset, span: tuple[float, float]) -> dict[str, float]:
    """Physical figures measured on the time span ``[start, end)`` [s] (see the module docstring)."""
    return {**_odometry_fit(dataset, span), **_sensor_fit(dataset, span)}


def config_from_fit(fit: dict[str, float], base: ReplayConfig | None = None) -> ReplayConfig:
    """The replay config the docs' rules make of a fit: two significant digits, sensor stds inflated."""
    base = base or ReplayConfig()

    def rounded(value: float, step: float) -> float:
        return round(round(value / step) * step, 6)

    return replace(
        base,
        odometry_delay_s=rounded(fit["delay_s"], 0.05),
        speed_scale=rounded(fit["speed_scale"], 0.01),
        turn_scale=rounded(fit["turn_scale"], 0.01),
        range_scale=rounded(fit["range_scale"], 0.01),
        range_sigma_m=max(rounded(RANGE_INFLATION * fit["range_sigma_m"], 0.01), 0.02),
        range_sigma_per_m=rounded(RANGE_INFLATION * fit["range_sigma_per_m"], 0.01),
        bearing_sigma_rad=rounded(BEARING_INFLATION * fit["bearing_sigma_rad"], 0.005),
    )


def _score_span(
    dataset: MrclamDataset, config: ReplayConfig, mode: str, seed: int, span: tuple[float, float]
) -> dict[str, float]:
    result = replay(dataset, mode, np.random.default_rng(seed), config)
    inside = (result.times >= span[0]) & (result.times < span[1])
    scores = score_all(dataset, result.times[inside], result.estimates[inside], result.covariances[inside])
    return {
        "rmse_m": float(np.mean([s.rmse_m for s in scores])),
        "max_rmse_m": float(max(s.rmse_m for s in scores)),
        "nees_median": float(np.median([s.nees_median for s in scores])),
    }


def cross_validate(dataset: MrclamDataset, modes: Sequence[str], seeds: Sequence[int], n_particles: int = 500) -> dict[str, Any]:
    """Fit on each half, score the other half with that fit and with the defaults (paired by seed)."""
    middle = 0.5 * dataset.end_time_s
    halves = {"first": (0.0, middle), "second": (middle, dataset.end_time_s + 1.0)}
    folds = []
    for fit_name, score_name in (("first", "second"), ("second", "first")):
        fit = fit_calibration(dataset, halves[fit_name])
        config = config_from_fit(fit, ReplayConfig(n_particles=n_particles))
        rows = {}
        for mode in modes:
            for label, cfg in (("fitted", config), ("default", ReplayConfig(n_particles=n_particles))):
                runs = [_score_span(dataset, cfg, mode, seed, halves[score_name]) for seed in seeds]
                rows[f"{mode}/{label}"] = {k: float(np.mean([r[k] for r in runs])) for k in runs[0]}
        names = (
            "odometry_delay_s", "speed_scale", "turn_scale", "range_scale", "range_sigma_m", "range_sigma_per_m",
            "bearing_sigma_rad",
        )
        chosen = {k: getattr(config, k) for k in names}
        folds.append({"fit_on": fit_name, "score_on": score_name, "fit": fit, "config": chosen, "scores": rows})
    return {"halves": halves, "folds": folds}


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m coopnav_env.mrclam.calibration``: print the 2-fold cross-validation as JSON."""
    parser = make_parser("mrclam-calibrate", main.__doc__)
    parser.add_argument("--data", type=Path, default=None, help=DATA_HELP)
    parser.add_argument("--dataset", type=int, default=6, help="dataset number when --data holds several")
    parser.add_argument("--modes", nargs="+", default=["landmarks", "cooperative"], help="replay modes to cross-validate")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="filter seeds per fold")
    parser.add_argument("--particles", type=int, default=500, help="particles per robot")
    args = parser.parse_args(argv)
    dataset = load_dataset(resolve_dataset_dir(args.data if args.data is not None else default_data_dir(), args.dataset))
    print(json.dumps(cross_validate(dataset, args.modes, args.seeds, args.particles), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
