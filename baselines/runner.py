"""Run one episode of a scripted policy and record what the metrics need.

The policy gets observations only; ground truth from ``info`` goes into the
:class:`Trace` for metrics and figures, never back to the policy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

import coopnav_env
from baselines.policy import ScriptedPolicy
from coopnav_env.filter.kinematics import FloatArray


@dataclass
class Trace:
    """Per-step records of one episode (T steps, N robots)."""

    dt_s: float
    true_poses: list[FloatArray] = field(default_factory=list)  # (N, 3) each
    estimates: list[FloatArray] = field(default_factory=list)  # (N, 3) each
    errors: list[FloatArray] = field(default_factory=list)  # (N,) position error [m]
    nees: list[FloatArray] = field(default_factory=list)  # (N,) normalized estimation error squared
    teammate_terms: list[FloatArray] = field(default_factory=list)  # (N,) teammate terms fused this step
    particles: list[tuple[int, FloatArray]] = field(default_factory=list)  # (step, (N, K, 2)) snapshots
    collisions: FloatArray | None = None
    obstacles: tuple[Any, ...] = ()
    policy_done_step: int | None = None


def run_episode(
    policy: ScriptedPolicy,
    seed: int,
    extra_s: float = 10.0,
    snapshot_every: int = 0,
    max_steps: int | None = None,
    **env_overrides: Any,
) -> Trace:
    """Run ``policy`` on its scenario with ``seed`` until it reports done (+ ``extra_s``) or time runs out.

    Args:
        snapshot_every: keep 60 particles per robot every this many steps (0: none).
        max_steps: cap on steps (default: the env's ``max_cycles``).
    """
    env = coopnav_env.parallel_env(**policy.env_kwargs(seed, **env_overrides))
    observations, infos = env.reset(seed=seed)
    policy.configure(env)
    policy.reset(observations)
    trace = Trace(dt_s=env.config.dt_s, obstacles=env.world.obstacles if env.world else ())
    agents = list(env.possible_agents)
    limit = max_steps if max_steps is not None else env.config.max_cycles
    extra_steps = int(extra_s / env.config.dt_s)
    step = 0
    done_at: int | None = None
    while env.agents and step < limit:
        observations, _, _, _, infos = env.step(policy.act(observations))
        step += 1
        trace.true_poses.append(np.array([infos[a]["true_pose"] for a in agents]))
        trace.estimates.append(np.array([infos[a]["estimate"] for a in agents]))
        trace.errors.append(np.array([infos[a]["position_error"] for a in agents]))
        trace.nees.append(np.array([infos[a]["nees"] for a in agents]))
        trace.teammate_terms.append(np.array([infos[a]["teammate_terms"] for a in agents]))
        if snapshot_every and step % snapshot_every == 0:
            particles = env.localizer.filter.particles[:, :: max(env.config.filter.n_particles // 60, 1), :2]
            trace.particles.append((step, particles.copy()))
        if done_at is None and policy.done:
            done_at = step
            trace.policy_done_step = step
        if done_at is not None and step - done_at >= extra_steps:
            break
    trace.collisions = np.array([infos[a]["collisions"] for a in agents])
    env.close()
    return trace
