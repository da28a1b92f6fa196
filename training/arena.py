"""Arena: every policy on the same scenarios, held-out seeds and competition reward.

    python -m training.arena --scenario tiny_loop --policies random still route_follower \\
        models/tiny_loop/model.zip --episodes 20 --out docs/arena

Writes ``leaderboard.md`` and ``leaderboard.csv``: per (scenario, policy) the
mean return, mean and max localization error [m], loop time [s], route
completion (fraction of routed robots that closed their loop), collisions, each
with a 95% confidence interval over episodes (Student t). Evaluation seeds
start at ``--first-seed`` (default 100000) and must not overlap a model's
training reset seeds (checked).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from training.policies import Controller, SB3Controller, make_controller
from training.scenarios import Scenario, get_scenario
from training.task import CoopNavTask

METRICS = ("return", "mean_error_m", "max_error_m", "loop_time_s", "route_completion", "collisions")
# Two-sided 95% Student t quantiles by degrees of freedom; 1.96 beyond the table.
_T95 = {1: 12.71, 2: 4.30, 3: 3.18, 4: 2.78, 5: 2.57, 6: 2.45, 7: 2.36, 8: 2.31, 9: 2.26, 10: 2.23}
_T95.update({12: 2.18, 15: 2.13, 20: 2.09, 30: 2.04})


def t95(dof: int) -> float:
    keys = [k for k in sorted(_T95) if k <= dof]
    return _T95[keys[-1]] if keys and dof <= 30 else 1.96


def run_episode(task: CoopNavTask, controller: Controller, seed: int) -> dict[str, float]:
    """One episode; returns the metrics of :data:`METRICS` (return is the mean per robot)."""
    obs, infos = task.reset(seed=seed)
    controller.reset(task, seed, obs)
    returns = np.zeros(task.n_agents)
    errors: list[list[float]] = []
    while task.agents:
        obs, rewards, _, _, infos = task.step(controller.act(task, obs))
        returns += [rewards[a] for a in task.possible_agents]
        errors.append([infos[a]["position_error"] for a in task.possible_agents])
    routed = [i for i, required in enumerate(task.scenario.required) if required]
    loop_times = task.loop_time_s[routed]
    completed = ~np.isnan(loop_times)
    return {
        "return": float(returns.mean()),
        "mean_error_m": float(np.mean(errors)),
        "max_error_m": float(np.max(errors)),
        "loop_time_s": float(loop_times.max()) if completed.all() else math.nan,
        "route_completion": float(completed.mean()) if routed else 1.0,
        "collisions": float(sum(infos[a]["collisions"] for a in task.possible_agents)),
    }


def summarize(values: list[float]) -> tuple[float, float, int]:
    """Mean, 95% CI half-width and count of the finite values."""
    finite = np.asarray([v for v in values if math.isfinite(v)])
    if len(finite) == 0:
        return math.nan, math.nan, 0
    if len(finite) == 1:
        return float(finite[0]), math.nan, 1
    return float(finite.mean()), t95(len(finite) - 1) * float(finite.std(ddof=1)) / math.sqrt(len(finite)), len(finite)


@dataclass
class Entry:
    scenario: str
    policy: str
    team: int
    episodes: list[dict[str, float]]
    seconds: float


def scenario_for(controller: Controller, scenario_name: str) -> Scenario | None:
    """The team a controller plays on ``scenario_name`` (None: the controller does not apply)."""
    if isinstance(controller, SB3Controller):
        meta = controller.meta
        if meta.get("scenario", scenario_name) != scenario_name:
            return None
        return get_scenario(scenario_name, n_robots=meta.get("n_robots"), team=meta.get("team"))
    team = getattr(controller, "team", None)
    try:
        return team(scenario_name) if team is not None else get_scenario(scenario_name)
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
            scenario = scenario_for(controller, scenario_name)
            if scenario is None:
                continue
            task = CoopNavTask(scenario, controller.action_mode)
            start = time.perf_counter()
            episodes = [run_episode(task, controller, seed) for seed in seeds]
            entries.append(Entry(scenario_name, controller.name, scenario.n_robots, episodes, time.perf_counter() - start))
    return entries


def _fmt(mean: float, half: float) -> str:
    if math.isnan(mean):
        return "n/a"
    return f"{mean:.3f}" if math.isnan(half) else f"{mean:.3f} ± {half:.3f}"


def write_leaderboard(entries: list[Entry], out: Path) -> str:
    """Write ``leaderboard.csv`` and ``leaderboard.md`` into ``out``; returns the markdown."""
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    for entry in entries:
        row: dict[str, Any] = {"scenario": entry.scenario, "policy": entry.policy, "team": entry.team}
        row["episodes"] = len(entry.episodes)
        for metric in METRICS:
            mean, half, count = summarize([e[metric] for e in entry.episodes])
            row[metric], row[f"{metric}_ci95"], row[f"{metric}_n"] = mean, half, count
        rows.append(row)
    rows.sort(key=lambda r: (r["scenario"], -r["return"] if math.isfinite(r["return"]) else math.inf))
    with (out / "leaderboard.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    header = "| scenario | policy | robots | return | mean error [m] | max error [m] | loop time [s] | completion | collisions |"
    lines = [header, "|" + "---|" * 9]
    for r in rows:
        cells = [_fmt(r[m], r[f"{m}_ci95"]) for m in METRICS]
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
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", nargs="+", default=["tiny_loop"])
    policies_help = "random, still, route_follower, scripted:<name>, all-scripted, or path/model.zip"
    parser.add_argument("--policies", nargs="+", default=["random", "still", "route_follower"], help=policies_help)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=100_000)
    parser.add_argument("--out", type=Path, default=Path("runs/arena"))
    parser.add_argument("--include", type=Path, nargs="*", default=[], help="merge rows of earlier runs (their --out dirs)")
    args = parser.parse_args(argv)
    specs: list[str] = []
    for spec in args.policies:
        if spec == "all-scripted":
            from training.policies import scripted_factories

            specs += [f"scripted:{name}" for name in scripted_factories()]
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
