"""Team metrics of one episode, computed once per team episode (never once per robot).

The same numbers the arena's leaderboard reports (:data:`METRICS`): return (team mean per robot of
the summed reward), position error averaged over every robot and step and its maximum [m], the
time the last required robot closed its loop [s] (NaN if one did not), the fraction of required
robots that closed their loop, and the team's collisions. The errors are ground truth from
``info``: metrics only, never observed by a policy.

:class:`EpisodeStats` accumulates them step by step (training, :mod:`training.vec_env`) or from a
whole :class:`coopnav_env.Trace` (the arena); :class:`TeamMetricsCallback` writes them to
TensorBoard under ``team/``; :class:`AgentStepProgressBar` counts agent-steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

METRICS = ("return", "mean_error_m", "max_error_m", "loop_time_s", "route_completion", "collisions")
TEAM_EPISODE_KEY = "team_episode"  # info key of a copy's first slot when its team episode ends


class EpisodeStats:
    """Running sums of one team episode (``n_robots`` robots)."""

    def __init__(self, n_robots: int) -> None:
        self.n_robots = n_robots
        self.reset()

    def reset(self) -> None:
        self.steps = 0
        self.error_sum_m = 0.0
        self.error_max_m = 0.0
        self.reward_sum = np.zeros(self.n_robots)

    def add(self, errors_m: Sequence[float] | np.ndarray, rewards: Sequence[float] | np.ndarray) -> None:
        """One step: each robot's position error [m] and reward."""
        errors = np.asarray(errors_m, dtype=np.float64)
        self.steps += 1
        self.error_sum_m += float(errors.sum())
        self.error_max_m = max(self.error_max_m, float(errors.max()))
        self.reward_sum += np.asarray(rewards, dtype=np.float64)

    def result(self, final_infos: dict[str, Any], agents: Sequence[str], required: Sequence[bool]) -> dict[str, float]:
        """The episode's :data:`METRICS` from the last step's infos (``loop_time_s``, ``collisions``)."""
        if self.steps == 0:
            raise ValueError("no steps recorded in this episode")
        routed = [a for a, req in zip(agents, required, strict=True) if req]
        loop_times = np.array([final_infos[a]["loop_time_s"] or math.nan for a in routed], dtype=np.float64)
        completed = ~np.isnan(loop_times)
        return {
            "return": float(self.reward_sum.mean()),
            "mean_error_m": self.error_sum_m / (self.steps * self.n_robots),
            "max_error_m": self.error_max_m,
            "loop_time_s": float(loop_times.max()) if completed.all() and routed else math.nan,
            "route_completion": float(completed.mean()) if routed else 1.0,
            "collisions": float(sum(final_infos[a]["collisions"] for a in agents)),
            "steps": float(self.steps),
        }


class TeamMetricsCallback(BaseCallback):
    """Logs every finished team episode's metrics (``team/<metric>``, means over the log interval).

    Reads :data:`TEAM_EPISODE_KEY` from the step's infos, which :class:`training.vec_env.TaskRunner`
    puts in the first slot of a copy only, so a 3-robot episode is one sample, not three.
    ``loop_time_s`` averages the episodes that closed every required loop.
    """

    def __init__(self) -> None:
        super().__init__()
        self.episodes = 0

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            episode = info.get(TEAM_EPISODE_KEY)
            if episode is None:
                continue
            self.episodes += 1
            for name in (*METRICS, "steps"):
                if math.isfinite(episode[name]):
                    self.logger.record_mean(f"team/{name}", episode[name])
        self.logger.record("team/episodes", self.episodes)
        return True


class AgentStepProgressBar(BaseCallback):
    """A tqdm bar in agent-steps (every robot's step is a PPO sample), up to the last whole rollout.

    PPO collects ``n_steps`` steps of every slot per rollout and stops after the rollout that
    passes ``total_timesteps``, so the bar's total is rounded up to whole rollouts and ends at 100 %.
    """

    def __init__(self) -> None:
        super().__init__()
        self.pbar: Any = None

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        per_rollout = self.training_env.num_envs * int(getattr(self.model, "n_steps", 1))
        remaining = self.locals["total_timesteps"] - self.model.num_timesteps
        total = math.ceil(remaining / per_rollout) * per_rollout
        self.pbar = tqdm(total=total, unit="agent-step", unit_scale=True, dynamic_ncols=True)

    def _on_step(self) -> bool:
        self.pbar.update(self.training_env.num_envs)  # one VecEnv step = one step of every slot
        return True

    def _on_training_end(self) -> None:
        self.pbar.refresh()
        self.pbar.close()
