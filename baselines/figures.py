"""Figures in the paper's style from the experiment traces (matplotlib, Agg).

Trajectories: reference dotted, true solid, estimated dashed, particle clouds
every 15 s, beacon as an open circle with its range dashed. Error vs time:
position error of the tracked robots (the first seed of the run), one curve per strategy.
"""

from __future__ import annotations

from pathlib import Path as FsPath
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from baselines import make_policy
from coopnav_env import CircleObstacle, load_obstacles

COLORS = ("tab:blue", "tab:red", "tab:green")


def trajectory_figure(trace: Any, setting: Any, path_out: FsPath) -> None:
    """One setting's kept run: paths, particle clouds, obstacles, beacon."""
    seed = int(trace["seed"]) if "seed" in trace else 0
    scenario = setting.world(seed)
    policy = make_policy(setting.policy, scenario, **setting.options)
    fig, ax = plt.subplots(figsize=(9.5, 5))
    for k, o in enumerate(load_obstacles(trace)):
        label = "obstacle" if k == 0 else None
        if isinstance(o, CircleObstacle):
            ax.add_patch(plt.Circle(o.center_m, o.radius_m, color="0.3", label=label))
        else:
            ax.add_patch(plt.Polygon(np.asarray(o.vertices_m), color="0.3", label=label))
    bx, by = scenario.beacon_xy
    ax.add_patch(plt.Circle((bx, by), scenario.beacon_range_m, fill=False, ls="--", color="0.5", lw=0.8, label="beacon range"))
    ax.plot(bx, by, "o", mfc="white", mec="k", ms=9, label="beacon")
    for k, path in enumerate(policy.reference_paths()):
        label = "reference path" if k == 0 else None
        ax.plot(*np.vstack([path.points, path.points[:1]]).T, ":", color="k", lw=1, label=label)
    tracked = set(trace["tracked"].tolist())
    for particles in trace["particles"]:
        for i in range(particles.shape[0]):
            ax.scatter(particles[i, :, 0], particles[i, :, 1], s=2, color=COLORS[i % 3], alpha=0.35, lw=0)
    if len(trace["particles"]):
        ax.scatter([], [], s=6, color="0.4", label="particles (every 15 s)")
    for i in range(trace["true"].shape[1]):
        lw = 1.6 if i in tracked else 0.8
        ax.plot(trace["true"][:, i, 0], trace["true"][:, i, 1], "-", color=COLORS[i % 3], lw=lw, label=f"robot {i} true")
        est = trace["est"][:, i]
        ax.plot(est[:, 0], est[:, 1], "--", color=COLORS[i % 3], lw=lw * 0.8, label=f"robot {i} estimated")
    ax.set_xlim(0, scenario.width_m)
    ax.set_ylim(0, scenario.height_m)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{setting.scenario}: {setting.label}, seed {seed} ({'clockwise' if seed % 2 else 'anti-clockwise'})")
    # Outside the axes: inside, the legend covered the path and an obstacle.
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    fig.savefig(path_out, dpi=80)
    plt.close(fig)


def error_figure(traces: dict[str, Any], title: str, path_out: FsPath) -> None:
    """Position error vs time of the tracked robots (mean over them), one curve per strategy."""
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    seeds = sorted({int(trace["seed"]) for trace in traces.values() if "seed" in trace})
    for label, trace in traces.items():
        err = trace["err"][:, trace["tracked"]].mean(axis=1)
        ax.plot(np.arange(1, len(err) + 1) * float(trace["dt"]), err, lw=1.2, label=label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("position error of the tracked robots [m]")
    ax.set_title(f"{title}, seed {', '.join(map(str, seeds))}" if seeds else title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path_out, dpi=80)
    plt.close(fig)


def make_figures(out: FsPath, settings: list[Any], seed: int = 0) -> None:
    """Every figure from the traces of ``seed`` under ``out/runs``."""
    figs = FsPath(out) / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    groups: dict[str, dict[str, Any]] = {}
    for setting in settings:
        file = FsPath(out) / "runs" / f"{setting.key}__seed{seed}_trace.npz"
        if not file.exists():
            continue
        trace = dict(np.load(file))
        trajectory_figure(trace, setting, figs / f"traj_{setting.key}.png")
        groups.setdefault(setting.figure, {})[f"{setting.scenario}: {setting.label}"] = trace
    titles = {"fig13": "big loop (Fig. 13)", "fig15": "second strategy, 3 robots (Fig. 15)", "fig17": "far path (Fig. 17)",
              "reference": "references on the big loop"}
    for figure, traces in groups.items():
        error_figure(traces, titles.get(figure, figure), figs / f"error_{figure}.png")
