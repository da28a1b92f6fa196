"""Arena: every policy on the same scenarios, held-out seeds and competition reward.

    python -m training.arena --scenario tiny_loop --policies random still route_follower \\
        runs/tiny/model.zip runs/tiny/checkpoints/ppo_50000_steps.zip all-scripted --episodes 20 --out docs/arena

Writes ``leaderboard.md``, ``leaderboard.csv``, ``paired.csv`` and ``episodes.json``
(:mod:`training.leaderboard`): per (scenario, policy) the mean return, mean and max localization
error [m], loop time [s], route completion (fraction of routed robots that closed their loop),
collisions, each with the mean, its 95% Student-t interval (``coopnav_env.stats``, scipy
quantiles) and the median over episodes; and every learned or reference policy against every
scripted strategy, paired by seed. Every episode runs through the shared runner
(``coopnav_env.run_episode``) on the task env with the controller's team, and is one team
episode (one sample, whatever the team's size).

A saved model (``model.zip`` or any checkpoint) is scored on the task its ``model.json`` names
(beside it or in its run folder), with its algorithm, observation version and ``VecNormalize``
statistics (:class:`training.policies.SB3Controller`). Evaluation seeds start at ``--first-seed``
(default 100000) and must not touch a model's training reset seeds, its validation seeds or the
range training episodes draw their seeds from (``DERIVED_SEEDS``): checked, refused with the overlap.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from coopnav_env import SCENARIOS, CoopNavTaskEnv, Team, get_scenario, make_parser, make_team, run_episode
from coopnav_env.tasks.task_env import DERIVED_SEEDS
from training.leaderboard import Entry, load_entries, write_leaderboard
from training.metrics import METRICS, EpisodeStats
from training.policies import Controller, SB3Controller, make_controller

__all__ = ["METRICS", "Entry", "episode_metrics", "evaluate", "held_out_violations", "load_entries", "task_for", "team_for",
           "trace_metrics", "write_leaderboard"]


def episode_metrics(task: CoopNavTaskEnv, controller: Controller, seed: int) -> dict[str, float]:
    """One team episode by the shared runner; the metrics of :data:`METRICS` (return is the mean per robot)."""
    return trace_metrics(task, run_episode(task, controller, seed))


def trace_metrics(task: CoopNavTaskEnv, trace: Any) -> dict[str, float]:
    """The metrics of :data:`METRICS` of an episode ``trace`` (``coopnav_env.run_episode``) run on ``task``."""
    episode = EpisodeStats(len(task.possible_agents))
    for errors, rewards in zip(trace.errors, trace.rewards, strict=True):
        episode.add(errors, rewards)
    return episode.result(trace.final_infos, task.possible_agents, task.team.required)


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


def task_for(controller: Controller, scenario_name: str, **kwargs: Any) -> CoopNavTaskEnv | None:
    """The task env ``controller`` plays on ``scenario_name`` (None: it does not apply), checked against a model.

    Raises:
        ValueError: when a saved model's observation or action size does not fit the task (names both sizes).
    """
    team = team_for(controller, scenario_name)
    if team is None:
        return None
    task = CoopNavTaskEnv(scenario_name, team=team, action_mode=controller.action_mode,
                          **{**getattr(controller, "task_kwargs", {}), **kwargs})
    if isinstance(controller, SB3Controller):
        controller.check_task(task)
    return task


def held_out_violations(meta: dict[str, Any], seeds: list[int]) -> list[str]:
    """Why ``seeds`` are not held out from a model with metadata ``meta`` (empty: they are)."""
    problems = []
    low, high = meta.get("train_reset_seeds") or [None, None]
    if low is not None:
        used = [s for s in seeds if low <= s <= high]
        if used:
            problems.append(f"seeds {used[0]}..{used[-1]} overlap the training reset seeds {low}..{high}")
    validation = sorted(set(seeds) & set(meta.get("validation_seeds") or []))
    if validation:
        problems.append(f"seeds {validation} were used to select the model (validation_seeds)")
    derived = [s for s in seeds if DERIVED_SEEDS[0] <= s < DERIVED_SEEDS[1]]
    if derived:
        problems.append(f"seeds {derived[0]}..{derived[-1]} lie in [{DERIVED_SEEDS[0]}, {DERIVED_SEEDS[1]}), "
                        "where training episodes draw their seeds")
    return problems


def check_held_out(controller: Controller, seeds: list[int]) -> None:
    """Refuse evaluation seeds a learned controller saw in training or selection.

    Raises:
        ValueError: naming the overlap.
    """
    if not isinstance(controller, SB3Controller):
        return
    problems = held_out_violations(controller.meta, seeds)
    if problems:
        raise ValueError(f"{controller.name}: " + "; ".join(problems) + "; pick another --first-seed")


def evaluate(controllers: list[Controller], scenarios: list[str], seeds: list[int]) -> list[Entry]:
    """Every controller on every scenario it applies to, one team episode per seed."""
    for controller in controllers:
        check_held_out(controller, seeds)
    entries = []
    for scenario_name in scenarios:
        for controller in controllers:
            task = task_for(controller, scenario_name)
            if task is None:
                continue
            start = time.perf_counter()
            episodes = [episode_metrics(task, controller, seed) for seed in seeds]
            kind = getattr(controller, "kind", "reference")
            entries.append(Entry(scenario_name, controller.name, task.team.n_robots, episodes, time.perf_counter() - start,
                                 list(seeds), kind))
    return entries


def main(argv: list[str] | None = None) -> None:
    parser = make_parser("arena", __doc__)
    parser.add_argument("--scenario", nargs="+", default=["tiny_loop"], choices=sorted(SCENARIOS), help="scenarios to score on")
    policies_help = "random, still, route_follower, scripted:<name>, all-scripted, or a saved model / checkpoint .zip"
    parser.add_argument("--policies", nargs="+", default=["random", "still", "route_follower"], help=policies_help)
    parser.add_argument("--episodes", type=int, default=20, help="episodes (seeds) per policy and scenario")
    parser.add_argument("--first-seed", type=int, default=100_000,
                        help="first evaluation seed (refused if it overlaps a model's training or validation seeds)")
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
    for controller in controllers:  # before any episode runs: a refused seed range costs nothing
        try:
            check_held_out(controller, seeds)
        except ValueError as error:
            parser.error(str(error))
    start = time.perf_counter()
    entries = evaluate(controllers, args.scenario, seeds)
    done = {(e.scenario, e.policy) for e in entries}
    for directory in args.include:
        entries += [e for e in load_entries(directory) if (e.scenario, e.policy) not in done]
    print(write_leaderboard(entries, args.out))
    print(f"{len(entries)} rows x {len(seeds)} episodes in {time.perf_counter() - start:.1f} s -> {args.out}")


if __name__ == "__main__":
    main()
