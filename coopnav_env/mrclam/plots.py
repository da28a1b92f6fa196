"""Figures of a replay (matplotlib, headless Agg backend; imported only when plotting)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from coopnav_env.mrclam.loader import MrclamDataset
from coopnav_env.mrclam.metrics import groundtruth_at
from coopnav_env.mrclam.replay import ReplayResult


def plot_trajectories(dataset: MrclamDataset, result: ReplayResult, path: Path, seed: int, dpi: int = 70) -> Path:
    """Ground truth, PF estimate and landmarks, one panel per robot [m]; ``seed`` is the filter's, for the title."""
    n = len(dataset.robots)
    fig, axes = plt.subplots(1, n, figsize=(3.0 * n, 4.6), sharex=True, sharey=True)
    for b, (ax, log) in enumerate(zip(np.atleast_1d(axes), dataset.robots, strict=True)):
        truth, valid = groundtruth_at(log, result.times)
        ax.plot(truth[valid, 0], truth[valid, 1], color="0.2", lw=0.8, label="ground truth")
        ax.plot(result.estimates[:, b, 0], result.estimates[:, b, 1], color="tab:blue", lw=0.6, alpha=0.8, label="PF estimate")
        ax.scatter(dataset.landmark_xy[:, 0], dataset.landmark_xy[:, 1], marker="^", color="tab:red", s=14, label="landmarks")
        ax.set_title(f"robot {log.subject}")
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
    np.atleast_1d(axes)[0].set_ylabel("y [m]")
    np.atleast_1d(axes)[0].legend(loc="lower left", fontsize=7)
    fig.suptitle(f"MRCLAM replay, mode {result.mode}, filter seed {seed} [m]")
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


ERROR_AXIS_TOP_M = 0.8  # shared y limit of the error rows [m]; larger errors are marked on the top edge


def plot_errors(dataset: MrclamDataset, result: ReplayResult, path: Path, seed: int, dpi: int = 70) -> Path:
    """Position error [m] against time [s] with the filter's own 2-sigma, one row per robot (``seed``: the filter's).

    Ticks along the bottom of each row mark landmark measurements (gaps are blind stretches).
    """
    n = len(dataset.robots)
    fig, axes = plt.subplots(n, 1, figsize=(10, 1.6 * n), sharex=True)
    for b, (ax, log) in enumerate(zip(np.atleast_1d(axes), dataset.robots, strict=True)):
        truth, valid = groundtruth_at(log, result.times)
        error = np.where(valid, np.hypot(*(result.estimates[:, b, :2] - truth[:, :2]).T), np.nan)
        two_sigma = 2.0 * np.sqrt(result.covariances[:, b, 0, 0] + result.covariances[:, b, 1, 1])
        ax.fill_between(result.times, 0.0, two_sigma, color="tab:blue", alpha=0.2, lw=0, label="PF 2 sigma")
        ax.plot(result.times, error, color="tab:blue", lw=0.7, label="PF error")
        landmark_times = log.meas_time[log.meas_subject >= 6]
        ax.plot(landmark_times, np.full(landmark_times.shape, -0.03), "|", color="tab:red", ms=3, alpha=0.5)
        ax.set_ylim(-0.06, ERROR_AXIS_TOP_M)
        clipped = error > ERROR_AXIS_TOP_M
        if np.any(clipped):  # a spike above the shared axis: mark where, and say how high it went
            ax.plot(result.times[clipped], np.full(int(clipped.sum()), ERROR_AXIS_TOP_M * 0.97), "^", color="tab:orange",
                    ms=3, label="above axis")
            ax.annotate(f"max {np.nanmax(error):.2f} m", (float(result.times[np.nanargmax(error)]), ERROR_AXIS_TOP_M * 0.97),
                        xytext=(4, -10), textcoords="offset points", fontsize=7, color="tab:orange")
        ax.set_ylabel(f"R{log.subject} [m]")
    np.atleast_1d(axes)[0].legend(loc="upper right", fontsize=7, ncol=2)
    np.atleast_1d(axes)[-1].set_xlabel("time [s]")
    fig.suptitle(f"MRCLAM position error, mode {result.mode}, filter seed {seed} (red ticks: landmark seen)")
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_recovery(
    dataset: MrclamDataset, results: dict[str, ReplayResult], robot: int, kidnap_s: float, path: Path, dpi: int = 80
) -> Path:
    """A kidnapped robot's position error [m] against time [s], one line per replay, with the filter's 2-sigma."""
    fig, ax = plt.subplots(figsize=(9, 3.4))
    log = dataset.robots[robot]
    for (label, result), color in zip(results.items(), ("tab:blue", "tab:orange", "tab:green"), strict=False):
        truth, valid = groundtruth_at(log, result.times)
        error = np.where(valid, np.hypot(*(result.estimates[:, robot, :2] - truth[:, :2]).T), np.nan)
        two_sigma = 2.0 * np.sqrt(result.covariances[:, robot, 0, 0] + result.covariances[:, robot, 1, 1])
        ax.plot(result.times, error, color=color, lw=1.0, label=f"{label}: error")
        ax.plot(result.times, two_sigma, color=color, lw=0.7, ls="--", label=f"{label}: 2 sigma")
    landmark_times = log.meas_time[log.meas_subject >= 6]
    ax.plot(landmark_times, np.full(landmark_times.shape, -0.05), "|", color="tab:red", ms=4, alpha=0.6)
    ax.axvline(kidnap_s, color="0.3", lw=0.8, ls=":")
    ax.set_xlim(kidnap_s - 30.0, max(float(r.times[-1]) for r in results.values()))
    ax.set_yscale("symlog", linthresh=0.1)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"robot {log.subject} error [m]")
    ax.legend(fontsize=7, ncol=2, loc="upper right")
    ax.set_title(f"Kidnapped robot {log.subject} at {kidnap_s:.0f} s (red ticks: landmark seen)")
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
