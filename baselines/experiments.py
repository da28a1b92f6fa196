"""The paper's experiments (Figs. 9-17) over many seeds, with tables, figures and findings.

Run ``coopnav experiments --first-seed K --seeds N --preset P --jobs J --out DIR``
(``--quick`` for a CI-sized check): seeds K .. K+N-1, the filter preset P
(``paper`` or ``consistent``, see ``FilterConfig``), with any ``FilterConfig`` key
overridden by ``--filter KEY=VALUE`` (repeatable; e.g. ``--filter n_particles=4096``:
a sensitivity study on the same seeds and noise streams). Every run has
:data:`EXPERIMENT_FILTER`'s 2048 particles per robot unless ``--filter`` says otherwise
(recorded per run as ``n_particles``). Odd seeds drive every path
clockwise, even seeds anti-clockwise. Ground truth from ``info`` is used here for metrics
only; the policies never see it.

Metrics per run, over the measured loop of the tracked robots (see
:attr:`baselines.policy.ScriptedPolicy.measure_loop`): mean and max position
error [m], error at loop closure [m], loop time [s], loops completed (true),
collisions (whole team), whether the loop closed, the median NEES of the tracked
robots over the loop (``nees_median``) and over its steps with teammate terms
(``nees_fusion_median``). Findings are judged by paired-by-seed differences
(same seed: same direction, obstacles and noise stream) whose 95% Student-t
interval excludes zero (:mod:`coopnav_env.stats`). A loop closes when the
robot's *true* progress along its reference path reaches the loop length
(minus 1 m), measured on the true pose with the same windowed projection the
controller uses on its estimate.
"""

from __future__ import annotations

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
from coopnav_env import FILTER_PRESETS, Path, ProgressTracker, Scenario, get_scenario, make_parser
from coopnav_env.config import ConfigError, FilterConfig
from coopnav_env.stats import Summary, bootstrap_summary, paired_difference

CLOSE_TOL_M = 1.0
METRICS = (
    "mean_error_m", "max_error_m", "closure_error_m", "loop_time_s", "loops_completed", "collisions",
    "nees_median", "nees_fusion_median",
)
CSV_FIELDS = (
    "setting", "scenario", "policy", "seed", "closed", "mean_error_m", "max_error_m", "loop_time_s", "nees_median",
    "nees_fusion_median", "closure_error_m", "final_error_m", "run_end_error_m", "loops_completed", "collisions", "figure",
    "clockwise", "preset", "n_particles", "filter_overrides", "steps", "wall_s",
)
Job = tuple["Setting", int, str, bool, str, dict[str, Any]]  # setting, seed, out, keep trace, preset, filter overrides
# The experiments' particle budget, beneath --filter (the scenarios' 256 is the training tasks' budget): at 256 the
# long leapfrogs' NEES is Monte Carlo error (docs/experiments.md, Round 6), not the fusion rule's.
EXPERIMENT_FILTER: dict[str, Any] = {"n_particles": 2048}


@dataclass(frozen=True)
class Setting:
    """One strategy on one scenario."""

    figure: str
    scenario: str
    policy: str
    options: dict[str, Any] = field(default_factory=dict)
    env_overrides: dict[str, Any] = field(default_factory=dict)  # env config sections merged over the scenario's
    suffix: str = ""
    scenario_options: dict[str, Any] = field(default_factory=dict)  # the scenario builder's (far_loop: stretch)

    def world(self, seed: int) -> Scenario:
        """The setting's scenario for ``seed`` (odd seeds clockwise)."""
        return get_scenario(self.scenario, clockwise=bool(seed % 2), **self.scenario_options)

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
    Setting("reference", "big_loop", "dead_reckoning"),
    Setting("extension", "big_loop", "opposite_directions", env_overrides=_SPREAD, suffix="+spread"),
    Setting("extension", "far_loop", "opposite_directions", env_overrides=_SPREAD, suffix="+spread"),
    # Issue 8's far path "long enough that both robots drift substantially before they first meet" (round 20).
    Setting("extension", "far_loop", "single_robot", suffix="+long", scenario_options={"stretch": 1.5}),
    Setting("extension", "far_loop", "opposite_directions", suffix="+long", scenario_options={"stretch": 1.5}),
)


def true_progress(path: Path, xy: np.ndarray) -> np.ndarray:
    """Unwrapped arc length [m] travelled along ``path`` by the points ``xy (T, 2)`` (windowed projection)."""
    tracker = ProgressTracker(path, window_m=6.0)
    tracker.reset(xy[0])
    return np.cumsum([tracker.step(p) for p in xy])


def run_metrics(
    setting: Setting, seed: int, trace: Trace, paths: list[Path], tracked: list[int], measure_loop: int
) -> dict[str, Any]:
    """Metrics of one run (ground truth from the trace; metrics only)."""
    true = np.asarray(trace.true_poses)
    errors = np.asarray(trace.errors)
    nees = np.asarray(trace.nees)
    fusing = np.asarray(trace.teammate_terms) > 0
    dt = trace.dt_s
    per_robot = []
    loop_nees: list[np.ndarray] = []
    fused_nees: list[np.ndarray] = []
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
        loop_nees.append(nees[lo:hi, i])
        fused_nees.append(nees[lo:hi, i][fusing[lo:hi, i]])
        per_robot.append({
            "closed": closed,
            "mean_error_m": float(window.mean()) if len(window) else math.nan,
            "max_error_m": float(window.max()) if len(window) else math.nan,
            "closure_error_m": float(errors[end, i]) if end is not None else math.nan,
            # Where the robot's measured run ends: its loop closure, or the last step if it never closed
            # (a robot that closed goes on driving only until its teammates close theirs).
            "final_error_m": float(errors[end if end is not None else -1, i]),
            "loop_time_s": float((hi - lo) * dt) if closed else math.nan,
            "loops_completed": int(np.floor((progress[-1] + CLOSE_TOL_M) / path.length)),
        })
    all_nees, all_fused = np.concatenate(loop_nees), np.concatenate(fused_nees)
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
        "nees_median": float(np.median(all_nees)) if len(all_nees) else math.nan,
        "nees_fusion_median": float(np.median(all_fused)) if len(all_fused) else math.nan,
        "final_error_m": float(np.max([r["final_error_m"] for r in per_robot])),
        "run_end_error_m": float(np.max(errors[-1, tracked])),
        "collisions": int(np.sum(trace.collisions)) if trace.collisions is not None else 0,
        "steps": len(errors),
        "per_robot": per_robot,
    }


def _job(args: Job) -> dict[str, Any]:
    setting, seed, out, keep_trace, preset, filter_overrides = args
    policy = make_policy(setting.policy, setting.world(seed), seed=seed, **setting.options)
    overrides = dict(setting.env_overrides)
    overrides["filter"] = {"preset": preset, **EXPERIMENT_FILTER, **overrides.get("filter", {}), **filter_overrides}
    t0 = time.perf_counter()
    trace = run_episode(policy, seed, snapshot_every=150 if keep_trace else 0, **overrides)
    result = run_metrics(setting, seed, trace, policy.reference_paths(), policy.tracked, policy.measure_loop)
    result["preset"] = preset
    result["filter_overrides"] = filter_overrides
    result["n_particles"] = particle_budget(filter_overrides)
    result["wall_s"] = time.perf_counter() - t0
    run_file(FsPath(out), setting, seed).write_text(json.dumps(result, indent=1))
    if keep_trace:
        trace.save(run_file(FsPath(out), setting, seed, "_trace.npz"), tracked=np.array(policy.tracked), seed=seed)
    return result


def run_file(out: FsPath, setting: Setting, seed: int, suffix: str = ".json") -> FsPath:
    """Where one run's result (``.json``) or trace (``_trace.npz``) lives under ``out/runs``."""
    return out / "runs" / f"{setting.key}__seed{seed}{suffix}"


def _finished_run(out: FsPath, job: Job) -> dict[str, Any] | None:
    """The saved result of ``job`` if an earlier run of the same preset and filter overrides left it in ``out/runs``."""
    setting, seed, _, keep_trace, preset, filter_overrides = job
    path = run_file(out, setting, seed)
    if not path.exists() or (keep_trace and not run_file(out, setting, seed, "_trace.npz").exists()):
        return None
    result: dict[str, Any] = json.loads(path.read_text())
    same = (result.get("preset") == preset and result.get("filter_overrides", {}) == filter_overrides
            and result.get("n_particles") == particle_budget(filter_overrides))
    return result if same else None


def particle_budget(filter_overrides: dict[str, Any]) -> int:
    """Particles per robot of a run with these ``--filter`` overrides."""
    return int({**EXPERIMENT_FILTER, **filter_overrides}["n_particles"])


def parse_filter_overrides(pairs: list[str], preset: str) -> dict[str, Any]:
    """``KEY=VALUE`` strings as ``FilterConfig`` overrides (VALUE read as JSON, else kept as text).

    Raises:
        ConfigError: for a malformed pair, an unknown key or an impossible value (checked
            against ``preset``'s settings).
    """
    overrides: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--filter takes KEY=VALUE, got {pair!r}")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        overrides[key.strip()] = value
    if "preset" in overrides:
        raise ConfigError("--filter cannot set the preset: use --preset")
    FilterConfig.from_preset(preset, **overrides)
    return overrides


def summarize_runs(results: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per setting: every metric's :class:`~coopnav_env.stats.Summary` and the loop closure rate."""
    out: dict[str, dict[str, Any]] = {}
    for key in dict.fromkeys(r["setting"] for r in results):
        rows = [r for r in results if r["setting"] == key]
        # Every metric is nonnegative: bootstrap intervals stay in the physical range (a t interval can go below 0).
        out[key] = {m: bootstrap_summary([float(r[m]) for r in rows]) for m in METRICS}
        out[key]["closure_rate"] = sum(r["closed"] for r in rows) / len(rows)
        out[key]["n"] = len(rows)
        out[key]["scenario"], out[key]["policy"] = rows[0]["scenario"], rows[0]["policy"]
    return out


def _fmt(summary: Summary) -> str:
    if math.isnan(summary.mean):
        return "n/a"
    return f"{summary.mean:.2f} [{summary.ci_low:.2f}, {summary.ci_high:.2f}] ({summary.median:.2f})"


TABLE_METRICS = ("mean_error_m", "max_error_m", "loop_time_s", "nees_median", "nees_fusion_median")


def markdown_table(summary: dict[str, dict[str, Any]]) -> str:
    """The results table, each cell ``mean [95% CI] (median)``, as markdown."""
    head = ("| scenario | strategy | n | closed | mean error [m] | max error [m] | loop time [s] | NEES median "
            "| NEES median, fusing |")
    lines = [head, "|" + "---|" * 9]
    for s in summary.values():
        cells = [s["scenario"], s["policy"], str(s["n"]), f"{100 * s['closure_rate']:.0f}%"] + [_fmt(s[m]) for m in TABLE_METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def by_seed(results: list[dict[str, Any]], key: str, metric: str) -> dict[int, float]:
    """``seed -> metric`` of one setting."""
    return {int(r["seed"]): float(r[metric]) for r in results if r["setting"] == key}


def compare(results: list[dict[str, Any]], lower: str, higher: str, metric: str = "mean_error_m") -> tuple[bool, str]:
    """Does ``lower`` have the lower metric, by the paired-by-seed 95% interval of ``lower - higher``?"""
    a, b = by_seed(results, lower, metric), by_seed(results, higher, metric)
    seeds = sorted(set(a) & set(b))
    if len(seeds) < 2:
        return False, f"{lower} vs {higher}: fewer than 2 paired seeds"
    paired = paired_difference([a[k] for k in seeds], [b[k] for k in seeds])
    holds = paired.significant and paired.difference.mean < 0
    d = paired.difference
    text = (f"{lower} - {higher} ({metric}) = {d.mean:.2f} [{d.ci_low:.2f}, {d.ci_high:.2f}], median {d.median:.2f}, "
            f"lower in {paired.a_better}/{d.n} seeds")
    return holds, text


FINDINGS: tuple[tuple[str, tuple[tuple[str, str, str], ...]], ...] = (
    ("1a big loop error: single > first > second(2) > second(3)", (
        ("big_loop__opposite_directions", "big_loop__single_robot", "mean_error_m"),
        ("big_loop__master_slaves_2", "big_loop__opposite_directions", "mean_error_m"),
        ("big_loop__master_slaves_3", "big_loop__master_slaves_2", "mean_error_m"))),
    ("1b big loop time grows with team size under the second strategy (2 < 3 robots)", (
        ("big_loop__master_slaves_2", "big_loop__master_slaves_3", "loop_time_s"),)),
    ("2a second strategy (3 robots): big loop error > short loop error", (
        ("short_loop__master_slaves_3", "big_loop__master_slaves_3", "mean_error_m"),)),
    ("2b second strategy (3 robots): Daisy lowest (below short and big loop), max error bounded", (
        ("daisy__master_slaves_3", "short_loop__master_slaves_3", "mean_error_m"),
        ("daisy__master_slaves_3", "big_loop__master_slaves_3", "mean_error_m"),
        ("daisy__master_slaves_3", "big_loop__master_slaves_3", "max_error_m"))),
    ("3a far path error: first > single > third > second", (
        ("far_loop__single_robot", "far_loop__opposite_directions", "mean_error_m"),
        ("far_loop__propagator", "far_loop__single_robot", "mean_error_m"),
        ("far_loop__master_slaves_3", "far_loop__propagator", "mean_error_m"))),
    ("3b far path: third closes the loop faster than second", (
        ("far_loop__propagator", "far_loop__master_slaves_3", "loop_time_s"),)),
)
# Acceptance of the consistent filter: every cooperative strategy below the lone robot on its scenario.
COOPERATIVE_GAINS = tuple(
    (f"{scenario}__{policy}", f"{scenario}__single_robot", "mean_error_m")
    for scenario, policy in (
        ("big_loop", "opposite_directions"), ("big_loop", "master_slaves_2"), ("big_loop", "master_slaves_3"),
        ("far_loop", "opposite_directions"), ("far_loop", "propagator"), ("far_loop", "master_slaves_3"),
    )
)


def check_findings(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """DESIGN.md section 2's findings: each holds when every inequality in it holds by its paired interval."""
    out = []
    for name, inequalities in (*FINDINGS, ("cooperative below single robot (every strategy)", COOPERATIVE_GAINS)):
        checks = [compare(results, lower, higher, metric) for lower, higher, metric in inequalities]
        out.append({"finding": name, "holds": all(ok for ok, _ in checks),
                    "inequalities": [{"holds": ok, "paired": text} for ok, text in checks]})
    return out


def main(argv: list[str] | None = None) -> int:
    parser = make_parser("experiments", __doc__)
    parser.add_argument("--first-seed", type=int, default=0, help="first seed; runs use seeds K .. K+N-1")
    parser.add_argument("--seeds", type=int, default=20, help="seeds per setting (N)")
    parser.add_argument("--preset", default="consistent", choices=sorted(FILTER_PRESETS), help="filter preset")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes")
    parser.add_argument("--out", default="out/experiments", help="folder for results.csv, summary.json, runs/ and figures/")
    parser.add_argument("--quick", action="store_true", help="2 seeds, the short settings only (a CI-time check)")
    parser.add_argument("--extensions", action="store_true", help="also run the settings beyond the paper")
    parser.add_argument("--only", default="", help="comma-separated setting keys or figure names to run")
    parser.add_argument("--filter", action="append", default=[], metavar="KEY=VALUE",
                        help="override a FilterConfig key of the preset (repeatable), e.g. n_particles=4096")
    parser.add_argument("--resume", action="store_true",
                        help="reuse the runs already in DIR/runs with the same preset and --filter overrides")
    args = parser.parse_args(argv)
    filter_overrides = parse_filter_overrides(args.filter, args.preset)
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
    first = args.first_seed
    seed_list = list(range(first, first + seeds))
    jobs: list[Job] = [
        (s, seed, str(out), seed == first, args.preset, filter_overrides) for s in settings for seed in seed_list
    ]
    jobs.sort(key=lambda j: "master_slaves" not in j[0].policy)  # long runs first keeps both cores busy
    done = [r for r in (_finished_run(out, job) for job in jobs) if r is not None] if args.resume else []
    finished = {(r["setting"], r["seed"]) for r in done}
    jobs = [j for j in jobs if (j[0].key, j[1]) not in finished]
    t0 = time.perf_counter()
    from tqdm import tqdm

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
        results = done + list(tqdm(pool.imap_unordered(_job, jobs), total=len(jobs), desc="runs"))
    elapsed = time.perf_counter() - t0
    results.sort(key=lambda r: (r["setting"], r["seed"]))
    with open(out / "results.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(CSV_FIELDS), extrasaction="ignore")
        writer.writeheader()
        writer.writerows({**r, "filter_overrides": json.dumps(r.get("filter_overrides", {}))} for r in results)
    summary = summarize_runs(results)
    order = {s.key: i for i, s in enumerate(SETTINGS + EXTENSIONS)}
    summary = dict(sorted(summary.items(), key=lambda kv: order.get(kv[0], 99)))
    findings = check_findings(results)
    worst = max(results, key=lambda r: r["final_error_m"])
    changed = ", ".join(f"{k}={v!r}" for k, v in filter_overrides.items())
    title = f"# Paper experiments, preset `{args.preset}`" + (f" with {changed}" if changed else "")
    text = [f"{title}\n\nSeeds {first}..{first + seeds - 1} per setting, {particle_budget(filter_overrides)} particles"
            f" per robot, {elapsed:.0f} s wall time with {args.jobs} jobs"
            + (f" ({len(done)} runs reused from an earlier invocation)" if done else "")
            + ". Cells: mean [95% percentile-bootstrap CI of the mean] (median); the findings' paired differences"
            " use Student-t intervals.\n",
            markdown_table(summary),
            f"\nLargest final error (a tracked robot's error where its measured loop ends): {worst['final_error_m']:.2f} m"
            f" ({worst['setting']}, seed {worst['seed']}).",
            "\n## Findings (paired by seed, 95% interval of the difference excludes 0)\n"]
    for f in findings:
        text.append(f"- {'HOLDS' if f['holds'] else 'does not hold'}: {f['finding']}")
        text += [f"  - {'yes' if q['holds'] else 'no'}: {q['paired']}" for q in f["inequalities"]]
    (out / "tables.md").write_text("\n".join(text) + "\n")
    plain = {k: {m: (v.as_dict() if isinstance(v, Summary) else v) for m, v in s.items()} for k, s in summary.items()}
    (out / "summary.json").write_text(json.dumps({"summary": plain, "findings": findings, "wall_s": elapsed}, indent=1))
    print("\n".join(text))
    try:
        from baselines.figures import make_figures

        make_figures(out, settings, first)
    except Exception as exc:  # figures are a convenience: never lose the numbers over a plot
        print(f"figures failed: {exc!r}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
