"""The arena's leaderboard: per (scenario, policy) summaries and paired-by-seed comparisons.

Every row is one policy's episodes on one scenario (one team episode per seed). Summaries are the
mean with its 95 % Student-t interval and the median (:func:`coopnav_env.stats.summarize`). Every
learned or reference row is compared with every scripted strategy's row on the same scenario and
seeds, paired by seed (:func:`coopnav_env.stats.paired_difference`): ``policy - strategy`` per
seed, its mean with a 95 % interval, how many seeds each side won, and whether the interval
excludes zero. Lower is better for errors and loop time, higher for the return.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coopnav_env import stats
from training.metrics import METRICS

PAIRED_METRICS = {"mean_error_m": "lower", "max_error_m": "lower", "loop_time_s": "lower", "return": "higher"}
KINDS = ("learned", "scripted", "reference")  # reference: constant, random and still controllers


@dataclass
class Entry:
    """One policy's episodes on one scenario, in the order of ``seeds``."""

    scenario: str
    policy: str
    team: int
    episodes: list[dict[str, float]]
    seconds: float
    seeds: list[int] | None = None  # None: loaded from a run that did not record them (not paired)
    kind: str = "reference"
    extra: dict[str, Any] = field(default_factory=dict)


def paired_rows(entries: list[Entry]) -> list[dict[str, Any]]:
    """Every non-scripted entry against every scripted one on the same scenario and seeds."""
    rows = []
    scripted = [e for e in entries if e.kind == "scripted"]
    for entry in entries:
        if entry.kind == "scripted" or entry.seeds is None:
            continue
        for other in scripted:
            if other.scenario != entry.scenario or other.seeds != entry.seeds:
                continue
            for metric, better in PAIRED_METRICS.items():
                comparison = stats.paired_difference([e[metric] for e in entry.episodes], [e[metric] for e in other.episodes])
                d = comparison.difference
                wins = comparison.a_better if better == "lower" else comparison.b_better
                rows.append({
                    "scenario": entry.scenario, "policy": entry.policy, "versus": other.policy, "metric": metric,
                    "better": better, "n": d.n, "difference": d.mean, "ci_low": d.ci_low, "ci_high": d.ci_high,
                    "median": d.median, "policy_better": wins,
                    "strategy_better": comparison.a_better + comparison.b_better - wins,
                    "separated": comparison.significant,
                })
    return rows


def _fmt(summary: stats.Summary) -> str:
    if summary.n == 0:
        return "n/a"
    if summary.n == 1:
        return f"{summary.mean:.3f}"
    return f"{summary.mean:.3f} [{summary.ci_low:.3f}, {summary.ci_high:.3f}] (median {summary.median:.3f})"


def _paired_markdown(rows: list[dict[str, Any]]) -> list[str]:
    if not rows:
        return []
    lines = ["", "Paired by seed: policy - strategy, mean [95 % interval] (median); wins: seeds where the policy "
             "(the strategy) did better.", "",
             "| scenario | policy | versus | metric | difference | wins | interval excludes 0 |", "|" + "---|" * 7]
    for r in rows:
        if r["n"] == 0:
            cell = "n/a"
        else:
            cell = f"{r['difference']:+.3f} [{r['ci_low']:+.3f}, {r['ci_high']:+.3f}] (median {r['median']:+.3f})"
        verdict = ("yes: policy better" if (r["difference"] < 0) == (r["better"] == "lower") else "yes: strategy better") \
            if r["separated"] else "no"
        lines.append(f"| {r['scenario']} | {r['policy']} | {r['versus']} | {r['metric']} ({r['better']} is better) | {cell} | "
                     f"{r['policy_better']} ({r['strategy_better']}) of {r['n']} | {verdict} |")
    return lines


def write_leaderboard(entries: list[Entry], out: Path) -> str:
    """Write ``leaderboard.csv``, ``paired.csv``, ``leaderboard.md`` and ``episodes.json`` into ``out``; returns the markdown."""
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    summaries: dict[tuple[str, str], dict[str, stats.Summary]] = {}
    for entry in entries:
        row: dict[str, Any] = {"scenario": entry.scenario, "policy": entry.policy, "kind": entry.kind, "team": entry.team}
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
    paired = paired_rows(entries)
    if paired:
        with (out / "paired.csv").open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(paired[0]))
            writer.writeheader()
            writer.writerows(paired)
    markdown = "\n".join(lines + _paired_markdown(paired)) + "\n"
    (out / "leaderboard.md").write_text(markdown)
    (out / "episodes.json").write_text(json.dumps([dataclasses.asdict(e) for e in entries]))
    return markdown


def load_entries(directory: Path) -> list[Entry]:
    """Entries saved by an earlier run (``episodes.json``), to merge into one leaderboard.

    Runs before seeds and kinds were recorded: no seeds (never paired), kind from the name.
    """
    from training.policies import SCRIPTED

    raw = json.loads((directory / "episodes.json").read_text())
    entries = []
    for r in raw:
        name = r["policy"]
        learned = ":" in name and "@" not in name  # e.g. ppo:run, not route_follower@convoy:3
        kind = r.get("kind") or ("scripted" if name in SCRIPTED else "learned" if learned else "reference")
        entries.append(Entry(r["scenario"], r["policy"], r["team"], r["episodes"], r["seconds"], r.get("seeds"), kind,
                             r.get("extra", {})))
    return entries
