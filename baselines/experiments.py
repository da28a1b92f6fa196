"""The paper's experiments (Figs. 9-17) over many seeds, with tables, figures and findings.

Run ``python -m baselines.experiments --seeds 20 --jobs 2 --out out/experiments``
(``--quick`` for a CI-sized check). Odd seeds drive every path clockwise, even
seeds anti-clockwise. Ground truth from ``info`` is used here for metrics
only; the policies never see it.

Metrics per run, over the measured loop of the tracked robots (see
:attr:`baselines.policy.ScriptedPolicy.measure_loop`): mean and max position
error [m], error at loop closure [m], loop time [s], loops completed (true),
collisions (whole team) and whether the loop closed. A loop closes when the
robot's *true* progress along its reference path reaches the loop length
(minus 1 m), measured on the true pose with the same windowed projection the
controller uses on its estimate.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import multiprocessing
import os
import time
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from baselines import make_policy
from baselines.runner import Trace, run_episode
from coopnav_env.nav.paths import Path
from coopnav_env.tasks.scenarios import get_scenario

CLOSE_TOL_M = 1.0
METRICS = ("mean_error_m", "max_error_m", "closure_error_m", "loop_time_s", "loops_completed", "collisions")


@dataclass(frozen=True)
class Setting:
    """One strategy on one scenario."""

    figure: str
    scenario: str
    policy: str
    options: dict[str, Any] = field(default_factory=dict)
    env_overrides: dict[str, Any] = field(default_factory=dict)  # env config sections merged over the scenario's
    suffix: str = ""

    @property
    def label(self) -> str:
        n = self.options.get("n_robots")
        return (f"{self.policy}_{n}" if n else self.policy) + self.suffix

    @property
    def key(self) -> str:
        return f"{self.scenario}__{self.label}"


SETTINGS = (
    Setting("fig13", "big_loop", "single_robot"),
    Setting("fig13", "big_loop", "opposite_directions"),
    Setting("fig13", "big_loop", "master_slaves", {"n_robots": 2}),
    Setting("fig13", "big_loop", "master_slaves", {"n_robots": 3}),
    Setting("reference", "big_loop", "dead_reckoning"),
    Setting("reference", "big_loop", "random"),
    Setting("fig15", "short_loop", "master_slaves", {"n_robots": 3}),
    Setting("fig15", "daisy", "master_slaves", {"n_robots": 3}),
    Setting("fig17", "far_loop", "single_robot"),
    Setting("fig17", "far_loop", "opposite_directions"),
    Setting("fig17", "far_loop", "propagator"),
    Setting("fig17", "far_loop", "master_slaves", {"n_robots": 3}),
)

# Beyond the paper: the first strategy with the teammate's belief spread in the likelihood (DESIGN 3).
_SPREAD: dict[str, Any] = {"filter": {"teammate_uncertainty": True}}
EXTENSIONS = (
    Setting("extension", "big_loop", "opposite_directions", env_overrides=_SPREAD, suffix="+spread"),
    Setting("extension", "far_loop", "opposite_directions", env_overrides=_SPREAD, suffix="+spread"),
)


def true_progress(path: Path, xy: np.ndarray) -> np.ndarray:
    """Unwrapped arc length [m] travelled along ``path`` by the points ``xy (T, 2)`` (windowed projection)."""
    s = path.nearest(xy[0])
    out, total = np.zeros(len(xy)), 0.0
    for t, p in enumerate(xy):
        new = path.nearest(p, s, 6.0)
        total += path.progress_delta(s, new)
        s = new
        out[t] = total
    return out


def run_metrics(
    setting: Setting, seed: int, trace: Trace, paths: list[Path], tracked: list[int], measure_loop: int
) -> dict[str, Any]:
    """Metrics of one run (ground truth from the trace; metrics only)."""
    true = np.asarray(trace.true_poses)
    errors = np.asarray(trace.errors)
    dt = trace.dt_s
    per_robot = []
    for i in tracked:
        path = paths[i]
        progress = true_progress(path, true[:, i, :2])
        closures = [int(np.argmax(progress >= k * path.length - CLOSE_TOL_M)) if np.any(progress >= k * path.length - CLOSE_TOL_M)
                    else None for k in range(1, measure_loop + 1)]
        begin = 0 if measure_loop == 1 else closures[measure_loop - 2]
        end = closures[-1]
        closed = begin is not None and end is not None
        lo = begin or 0
        hi = (end + 1) if end is not None else len(errors)
        window = errors[lo:hi, i]
        per_robot.append({
            "closed": closed,
            "mean_error_m": float(window.mean()) if len(window) else math.nan,
            "max_error_m": float(window.max()) if len(window) else math.nan,
            "closure_error_m": float(errors[end, i]) if end is not None else math.nan,
            "loop_time_s": float((hi - lo) * dt) if closed else math.nan,
            "loops_completed": int(np.floor((progress[-1] + CLOSE_TOL_M) / path.length)),
        })
    return {
        "setting": setting.key,
        "figure": setting.figure,
        "scenario": setting.scenario,
        "policy": setting.label,
        "seed": seed,
        "clockwise": bool(seed % 2),
        "closed": all(r["closed"] for r in per_robot),
        "mean_error_m": float(np.mean([r["mean_error_m"] for r in per_robot])),
        "max_error_m": float(np.max([r["max_error_m"] for r in per_robot])),
        "closure_error_m": float(np.mean([r["closure_error_m"] for r in per_robot])),
        "loop_time_s": float(np.max([r["loop_time_s"] for r in per_robot])),
        "loops_completed": int(min(r["loops_completed"] for r in per_robot)),
        "collisions": int(np.sum(trace.collisions)) if trace.collisions is not None else 0,
        "steps": len(errors),
        "per_robot": per_robot,
    }


def _job(args: tuple[Setting, int, str, bool]) -> dict[str, Any]:
    setting, seed, out, keep_trace = args
    scenario = get_scenario(setting.scenario, clockwise=bool(seed % 2))
    policy = make_policy(setting.policy, scenario, seed=seed, **setting.options)
    t0 = time.perf_counter()
    trace = run_episode(policy, seed, snapshot_every=150 if keep_trace else 0, **setting.env_overrides)
    result = run_metrics(setting, seed, trace, policy.reference_paths(), policy.tracked, policy.measure_loop)
    result["wall_s"] = time.perf_counter() - t0
    runs = FsPath(out) / "runs"
    (runs / f"{setting.key}__seed{seed}.json").write_text(json.dumps(result, indent=1))
    if keep_trace:
        np.savez_compressed(
            runs / f"{setting.key}__seed{seed}_trace.npz",
            true=np.asarray(trace.true_poses), est=np.asarray(trace.estimates), err=np.asarray(trace.errors),
            steps=np.array([s for s, _ in trace.particles]), particles=np.array([p for _, p in trace.particles]),
            tracked=np.array(policy.tracked), dt=trace.dt_s,
            obstacles=np.array([[*o.center_m, o.radius_m] for o in trace.obstacles if hasattr(o, "center_m")]).reshape(-1, 3),
        )
    return result


# Student-t 0.975 quantiles by degrees of freedom (a lookup keeps scipy out of the dependencies).
_T975 = {1: 12.71, 2: 4.30, 3: 3.18, 4: 2.78, 5: 2.57, 6: 2.45, 7: 2.36, 8: 2.31, 9: 2.26, 10: 2.23,
         12: 2.18, 15: 2.13, 19: 2.09, 24: 2.06, 29: 2.05}


def ci95(values: list[float]) -> tuple[float, float, float]:
    """Mean and its 95% Student-t interval ``(mean, low, high)`` (NaNs dropped)."""
    v = np.asarray([x for x in values if not math.isnan(x)], dtype=np.float64)
    if len(v) == 0:
        return math.nan, math.nan, math.nan
    if len(v) == 1:
        return float(v[0]), float(v[0]), float(v[0])
    dof = len(v) - 1
    t = next((_T975[k] for k in sorted(_T975) if k >= dof), 1.96)
    half = t * float(v.std(ddof=1)) / math.sqrt(len(v))
    return float(v.mean()), float(v.mean() - half), float(v.mean() + half)


def summarize(results: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per setting: every metric's (mean, low, high) and the loop closure rate."""
    out: dict[str, dict[str, Any]] = {}
    for key in dict.fromkeys(r["setting"] for r in results):
        rows = [r for r in results if r["setting"] == key]
        out[key] = {m: ci95([float(r[m]) for r in rows]) for m in METRICS}
        out[key]["closure_rate"] = sum(r["closed"] for r in rows) / len(rows)
        out[key]["n"] = len(rows)
        out[key]["scenario"], out[key]["policy"] = rows[0]["scenario"], rows[0]["policy"]
    return out


def _fmt(ci: tuple[float, float, float]) -> str:
    m, lo, hi = ci
    return "n/a" if math.isnan(m) else f"{m:.2f} [{lo:.2f}, {hi:.2f}]"


def markdown_table(summary: dict[str, dict[str, Any]]) -> str:
    """The results table (mean [95% CI]) as markdown."""
    head = ("| scenario | strategy | n | closed | mean error [m] | max error [m] | error at closure [m] "
            "| loop time [s] | loops | collisions |")
    lines = [head, "|" + "---|" * 10]
    for s in summary.values():
        cells = [s["scenario"], s["policy"], str(s["n"]), f"{100 * s['closure_rate']:.0f}%"] + [_fmt(s[m]) for m in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _less(summary: dict[str, dict[str, Any]], a: str, b: str, metric: str = "mean_error_m") -> bool:
    """a's metric is below b's with non-overlapping 95% intervals."""
    if a not in summary or b not in summary:
        return False
    return bool(summary[a][metric][2] < summary[b][metric][1])


def check_findings(summary: dict[str, dict[str, Any]]) -> list[tuple[str, bool]]:
    """DESIGN.md section 2's findings, each as (statement, holds with non-overlapping 95% CIs)."""
    b, f = "big_loop__", "far_loop__"
    ms3 = "master_slaves_3"
    return [
        ("1a big loop error: single > first > second(2) > second(3)",
         _less(summary, b + "opposite_directions", b + "single_robot")
         and _less(summary, b + "master_slaves_2", b + "opposite_directions")
         and _less(summary, b + ms3, b + "master_slaves_2")),
        ("1b big loop time grows with team size under the second strategy (2 < 3 robots)",
         _less(summary, b + "master_slaves_2", b + ms3, "loop_time_s")),
        ("2a second strategy (3 robots): big loop error > short loop error",
         _less(summary, "short_loop__" + ms3, b + ms3)),
        ("2b second strategy (3 robots): Daisy lowest (below short and big loop), max error bounded",
         _less(summary, "daisy__" + ms3, "short_loop__" + ms3) and _less(summary, "daisy__" + ms3, b + ms3)
         and _less(summary, "daisy__" + ms3, b + ms3, "max_error_m")),
        ("3a far path error: first > single > third > second",
         _less(summary, f + "single_robot", f + "opposite_directions") and _less(summary, f + "propagator", f + "single_robot")
         and _less(summary, f + ms3, f + "propagator")),
        ("3b far path: third closes the loop faster than second", _less(summary, f + "propagator", f + ms3, "loop_time_s")),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", default="out/experiments")
    parser.add_argument("--quick", action="store_true", help="2 seeds, the short settings only (a CI-time check)")
    parser.add_argument("--extensions", action="store_true", help="also run the settings beyond the paper")
    parser.add_argument("--only", default="", help="comma-separated setting keys or figure names to run")
    args = parser.parse_args(argv)
    settings = list(SETTINGS) + (list(EXTENSIONS) if args.extensions else [])
    seeds = args.seeds
    if args.quick:
        seeds = min(seeds, 2)
        settings = [s for s in settings if s.scenario == "short_loop" or s.policy in ("single_robot", "propagator")]
    if args.only:
        wanted = set(args.only.split(","))
        settings = [s for s in settings if s.key in wanted or s.figure in wanted]
    out = FsPath(args.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    jobs = [(s, seed, str(out), seed == 0) for s in settings for seed in range(seeds)]
    jobs.sort(key=lambda j: "master_slaves" not in j[0].policy)  # long runs first keeps both cores busy
    t0 = time.perf_counter()
    from tqdm import tqdm

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
        results = list(tqdm(pool.imap_unordered(_job, jobs), total=len(jobs), desc="runs"))
    elapsed = time.perf_counter() - t0
    results.sort(key=lambda r: (r["setting"], r["seed"]))
    with open(out / "results.csv", "w", newline="") as fh:
        fields = ["setting", "figure", "scenario", "policy", "seed", "clockwise", "closed", *METRICS, "steps", "wall_s"]
        writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(results)
    summary = summarize(results)
    order = {s.key: i for i, s in enumerate(SETTINGS + EXTENSIONS)}
    summary = dict(sorted(summary.items(), key=lambda kv: order.get(kv[0], 99)))
    findings = check_findings(summary)
    text = [f"# Paper experiments\n\n{seeds} seeds per setting, {elapsed:.0f} s wall time with {args.jobs} jobs.\n",
            markdown_table(summary), "\n## Findings (non-overlapping 95% intervals)\n"]
    text += [f"- {'HOLDS' if ok else 'does not hold'}: {name}" for name, ok in findings]
    (out / "tables.md").write_text("\n".join(text) + "\n")
    (out / "summary.json").write_text(json.dumps({"summary": summary, "findings": findings, "wall_s": elapsed}, indent=1))
    print("\n".join(text))
    try:
        from baselines.figures import make_figures

        make_figures(out, settings)
    except Exception as exc:  # figures are a convenience: never lose the numbers over a plot
        print(f"figures failed: {exc!r}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
