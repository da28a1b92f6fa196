"""Arena: every policy on the same scenarios, held-out seeds and competition reward.

    python -m training.arena --scenario tiny_loop --policies random still route_follower \\
        models/tiny_loop/model.zip --episodes 20 --out docs/arena

Writes ``leaderboard.md`` and ``leaderboard.csv``: per (scenario, policy) the
mean return, mean and max localization error [m], loop time [s], route
completion (fraction of routed robots that closed their loop), collisions, each
with the mean, its 95% Student-t interval (``coopnav_env.stats``, scipy quantiles) and the median
over episodes. Every episode runs through the shared runner (``coopnav_env.run_episode``) on the
task env (``coopnav_env.CoopNavTaskEnv``) with the controller's team. Evaluation seeds
start at ``--first-seed`` (default 100000) and must not overlap a model's
training reset seeds (checked).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coopnav_env import SCENARIOS, CoopNavTaskEnv, Team, get_scenario, make_parser, make_team, run_episode, stats
from training.policies import Controller, SB3Controller, make_controller

METRICS = ("return", "mean_error_m", "max_error_m", "loop_time_s", "route_completion", "collisions")


def episode_metrics(task: CoopNavTaskEnv, controller: Controller, seed: int) -> dict[str, float]:
    """One episode by the shared runner; the metrics of :data:`METRICS` (return is the mean per robot)."""
    trace = run_episode(task, controller, seed)
    routed = [i for i, required in enumerate(task.team.required) if required]
    infos = trace.final_infos
    loop_times = np.array([infos[task.possible_agents[i]]["loop_time_s"] or math.nan for i in routed])
    completed = ~np.isnan(loop_times)
    errors = np.asarray(trace.errors)
    return {
        "return": float(np.sum(trace.rewards, axis=0).mean()),
        "mean_error_m": float(errors.mean()),
        "max_error_m": float(errors.max()),
        "loop_time_s": float(loop_times.max()) if completed.all() else math.nan,
        "route_completion": float(completed.mean()) if routed else 1.0,
        "collisions": float(np.sum(trace.collisions)) if trace.collisions is not None else 0.0,
    }


@dataclass
class Entry:
    scenario: str
    policy: str
    team: int
    episodes: list[dict[str, float]]
    seconds: float


def team_for(controller: Controller, scenario_name: str) -> Team | None:
    """The team a controller plays on ``scenario_name`` (None: the controller does not apply)."""
    if isinstance(controller, SB3Controller):
        meta = controller.meta
        if meta.get("scenario", scenario_name) != scenario_name:
            return None
        return make_team(meta.get("team", "single"), get_scenario(scenario_name), meta.get("n_robots"))
    team = getattr(controller, "team", None)
    try:
        return team(scenario_name) if team is not None else make_team("single", get_scenario(scenario_name))
    except KeyError:  # e.g. the propagator strategy on a world without its paths
        return None


def check_held_out(controller: Controller, seeds: list[int]) -> None:
    meta = getattr(controller, "meta", {})
    low, high = meta.get("train_reset_seeds", [None, None])
    if low is not None and any(low <= s <= high for s in seeds):
        raise ValueError(f"evaluation seeds overlap the training reset seeds {low}..{high} of {controller.name}")


def evaluate(controllers: list[Controller], scenarios: list[str], seeds: list[int]) -> list[Entry]:
    entries = []
    for scenario_name in scenarios:
        for controller in controllers:
            check_held_out(controller, seeds)
            team = team_for(controller, scenario_name)
            if team is None:
                continue
            task = CoopNavTaskEnv(scenario_name, team=team, action_mode=controller.action_mode)
            start = time.perf_counter()
            episodes = [episode_metrics(task, controller, seed) for seed in seeds]
            entries.append(Entry(scenario_name, controller.name, team.n_robots, episodes, time.perf_counter() - start))
    return entries


def _fmt(summary: stats.Summary) -> str:
    if summary.n == 0:
        return "n/a"
    if summary.n == 1:
        return f"{summary.mean:.3f}"
    return f"{summary.mean:.3f} [{summary.ci_low:.3f}, {summary.ci_high:.3f}] (median {summary.median:.3f})"


def write_leaderboard(entries: list[Entry], out: Path) -> str:
    """Write ``leaderboard.csv`` and ``leaderboard.md`` into ``out``; returns the markdown."""
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    summaries: dict[tuple[str, str], dict[str, stats.Summary]] = {}
    for entry in entries:
        row: dict[str, Any] = {"scenario": entry.scenario, "policy": entry.policy, "team": entry.team}
        row["episodes"] = len(entry.episodes)
        per_metric = {m: stats.summarize([e[m] for e in entry.episodes]) for m in METRICS}
        summaries[(entry.scenario, entry.policy)] = per_metric
        for metric, summary in per_metric.items():
            row[metric], row[f"{metric}_median"] = summary.mean, summary.median
            row[f"{metric}_ci_low"], row[f"{metric}_ci_high"], row[f"{metric}_n"] = summary.ci_low, summary.ci_high, summary.n
        rows.append(row)
    rows.sort(key=lambda r: (r["scenario"], -r["return"] if math.isfinite(r["return"]) else math.inf))
    with (out / "leaderboard.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    header = "| scenario | policy | robots | return | mean error [m] | max error [m] | loop time [s] | completion | collisions |"
    lines = [header, "|" + "---|" * 9]
    for r in rows:
        cells = [_fmt(summaries[(r["scenario"], r["policy"])][m]) for m in METRICS]
        if r["loop_time_s_n"] < r["episodes"]:
            cells[3] += f" (n={r['loop_time_s_n']})"
        lines.append(f"| {r['scenario']} | {r['policy']} | {r['team']} | " + " | ".join(cells) + " |")
    markdown = "\n".join(lines) + "\n"
    (out / "leaderboard.md").write_text(markdown)
    raw = [dataclasses.asdict(e) for e in entries]
    (out / "episodes.json").write_text(json.dumps(raw))
    return markdown


def load_entries(directory: Path) -> list[Entry]:
    """Entries saved by an earlier run (``episodes.json``), to merge into one leaderboard."""
    raw = json.loads((directory / "episodes.json").read_text())
    return [Entry(r["scenario"], r["policy"], r["team"], r["episodes"], r["seconds"]) for r in raw]


def main(argv: list[str] | None = None) -> None:
    parser = make_parser("arena", __doc__)
    parser.add_argument("--scenario", nargs="+", default=["tiny_loop"], choices=sorted(SCENARIOS), help="scenarios to score on")
    policies_help = "random, still, route_follower, scripted:<name>, all-scripted, or path/model.zip"
    parser.add_argument("--policies", nargs="+", default=["random", "still", "route_follower"], help=policies_help)
    parser.add_argument("--episodes", type=int, default=20, help="episodes (seeds) per policy and scenario")
    parser.add_argument("--first-seed", type=int, default=100_000, help="first evaluation seed (must not overlap training seeds)")
    parser.add_argument("--out", type=Path, default=Path("runs/arena"), help="folder for the leaderboard (md, csv) and episodes")
    parser.add_argument("--include", type=Path, nargs="*", default=[], help="merge rows of earlier runs (their --out dirs)")
    args = parser.parse_args(argv)
    specs: list[str] = []
    for spec in args.policies:
        if spec == "all-scripted":
            from training.policies import scripted_names

            specs += [f"scripted:{name}" for name in scripted_names()]
        else:
            specs.append(spec)
    controllers = [make_controller(spec) for spec in specs]
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    start = time.perf_counter()
    entries = evaluate(controllers, args.scenario, seeds)
    done = {(e.scenario, e.policy) for e in entries}
    for directory in args.include:
        entries += [e for e in load_entries(directory) if (e.scenario, e.policy) not in done]
    print(write_leaderboard(entries, args.out))
    print(f"{len(entries)} rows x {len(seeds)} episodes in {time.perf_counter() - start:.1f} s -> {args.out}")


if __name__ == "__main__":
    main()
