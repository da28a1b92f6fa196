"""The one episode runner: any controller on the plain env or a task env, recorded in a :class:`Trace`.

A controller sees observations only; ground truth from ``info`` goes into the
trace for metrics and figures, never back to the controller. Shared by the
scripted experiments (``baselines``), the arena and training evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any, Protocol

import numpy as np

from coopnav_env.config import CircleObstacle, Obstacle, PolygonObstacle
from coopnav_env.filter.kinematics import FloatArray

N_SNAPSHOT_PARTICLES = 60  # particles kept per robot in a snapshot


class Controller(Protocol):
    """Maps observations to actions in its ``action_mode`` (``direct`` or a guided mode).

    An optional ``done`` attribute says the controller considers its mission over.
    """

    name: str
    action_mode: str

    def reset(self, env: Any, seed: int, observations: dict[str, np.ndarray]) -> None: ...

    def act(self, env: Any, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]: ...


@dataclass
class Trace:
    """Per-step records of one episode (T steps, N robots); ground truth for metrics only."""

    dt_s: float
    true_poses: list[FloatArray] = field(default_factory=list)  # (N, 3) each
    estimates: list[FloatArray] = field(default_factory=list)  # (N, 3) each
    errors: list[FloatArray] = field(default_factory=list)  # (N,) position error [m]
    rewards: list[FloatArray] = field(default_factory=list)  # (N,) reward of the step
    nees: list[FloatArray] = field(default_factory=list)  # (N,) normalized estimation error squared
    teammate_terms: list[FloatArray] = field(default_factory=list)  # (N,) teammate terms fused this step
    particles: list[tuple[int, FloatArray]] = field(default_factory=list)  # (step, (N, K, 2)) snapshots
    collisions: FloatArray | None = None
    obstacles: tuple[Any, ...] = ()  # CircleObstacle and PolygonObstacle
    policy_done_step: int | None = None
    final_infos: dict[str, Any] = field(default_factory=dict)

    def save(self, path: str | FsPath, **extra: Any) -> None:
        """Compressed ``.npz`` with every obstacle (circles as ``(x, y, r)``, polygons as vertex lists)."""
        circles = np.array([[*o.center_m, o.radius_m] for o in self.obstacles if isinstance(o, CircleObstacle)])
        polygons = [np.asarray(o.vertices_m) for o in self.obstacles if isinstance(o, PolygonObstacle)]
        sizes = np.array([len(p) for p in polygons], dtype=np.int64)
        np.savez_compressed(
            path,
            true=np.asarray(self.true_poses), est=np.asarray(self.estimates), err=np.asarray(self.errors),
            steps=np.array([s for s, _ in self.particles]), particles=np.array([p for _, p in self.particles]),
            dt=self.dt_s, obstacles=circles.reshape(-1, 3), polygon_sizes=sizes,
            polygon_vertices=np.concatenate(polygons) if polygons else np.zeros((0, 2)), **extra,
        )


def load_obstacles(trace: Any) -> tuple[Obstacle, ...]:
    """The obstacles of a trace saved by :meth:`Trace.save` (a loaded ``npz`` or dict)."""
    circles = tuple(CircleObstacle((float(x), float(y)), float(r)) for x, y, r in np.asarray(trace["obstacles"]).reshape(-1, 3))
    if "polygon_sizes" not in trace:
        return circles
    vertices = np.asarray(trace["polygon_vertices"])
    ends = np.cumsum(trace["polygon_sizes"])
    polygons = tuple(
        PolygonObstacle(tuple((float(x), float(y)) for x, y in vertices[end - size : end]))
        for size, end in zip(trace["polygon_sizes"], ends, strict=True)
    )
    return circles + polygons


def run_episode(
    env: Any,
    controller: Controller,
    seed: int,
    extra_s: float | None = None,
    snapshot_every: int = 0,
    max_steps: int | None = None,
) -> Trace:
    """Run ``controller`` on ``env`` (a plain or task env) from ``reset(seed=seed)``.

    Args:
        extra_s: stop this long [s] after the controller reports ``done`` (None: run to the env's end).
        snapshot_every: keep ``N_SNAPSHOT_PARTICLES`` particles per robot every this many steps (0: none).
        max_steps: cap on steps (default: until the env ends the episode).
    """
    observations, infos = env.reset(seed=seed)
    controller.reset(env, seed, observations)
    world = env.world
    trace = Trace(dt_s=env.config.dt_s, obstacles=world.obstacles if world is not None else ())
    agents = list(env.possible_agents)
    extra_steps = None if extra_s is None else int(extra_s / env.config.dt_s)
    step = 0
    while env.agents and (max_steps is None or step < max_steps):
        observations, rewards, _, _, infos = env.step(controller.act(env, observations))
        step += 1
        trace.true_poses.append(np.array([infos[a]["true_pose"] for a in agents]))
        trace.estimates.append(np.array([infos[a]["estimate"] for a in agents]))
        trace.errors.append(np.array([infos[a]["position_error"] for a in agents]))
        trace.rewards.append(np.array([rewards.get(a, 0.0) for a in agents]))
        trace.nees.append(np.array([infos[a]["nees"] for a in agents]))
        trace.teammate_terms.append(np.array([infos[a]["teammate_terms"] for a in agents]))
        if snapshot_every and step % snapshot_every == 0:
            stride = max(env.config.filter.n_particles // N_SNAPSHOT_PARTICLES, 1)
            trace.particles.append((step, env.localizer.filter.particles[:, ::stride, :2].copy()))
        if trace.policy_done_step is None and getattr(controller, "done", False):
            trace.policy_done_step = step
        if extra_steps is not None and trace.policy_done_step is not None and step - trace.policy_done_step >= extra_steps:
            break
    trace.collisions = np.array([infos[a]["collisions"] for a in agents])
    trace.final_infos = infos
    return trace
