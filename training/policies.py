"""Controllers the arena can run: learned (SB3), scripted baselines, random, never-moving.

Every controller follows :class:`coopnav_env.Controller`: it says which action mode
it speaks and maps a task env's observations to actions. Scripted strategies
(``baselines``) bring their own team (:class:`coopnav_env.Team`) and are adapted by
:class:`baselines.runner.PolicyController`.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any

import numpy as np

from coopnav_env import ConstantController, Controller, Team, get_scenario, make_team, route_follower, still

__all__ = ["ConstantController", "Controller", "RandomController", "SB3Controller", "ScriptedController", "make_controller"]


class RandomController:
    """Uniform random direct actions from a Generator seeded per episode."""

    name = "random"
    action_mode = "direct"

    def reset(self, env: Any, seed: int, observations: dict[str, np.ndarray]) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, env: Any, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: self._rng.uniform(-1.0, 1.0, 2) for a in env.agents}


class ScriptedController:
    """A scripted baseline (``baselines``) with its own team, fusion roles and time budget.

    ``team(scenario_name)`` builds the baseline for that world and returns its team;
    ``reset`` and ``act`` go to :class:`baselines.runner.PolicyController`.
    """

    action_mode = "direct"

    def __init__(self, name: str, strategy: str, **options: Any) -> None:
        self.name, self._strategy, self._options = name, strategy, options
        self._controller: Any = None

    def team(self, scenario_name: str) -> Team:
        from baselines import make_policy
        from baselines.runner import PolicyController

        self._controller = PolicyController(make_policy(self._strategy, get_scenario(scenario_name), **self._options))
        return self._controller.policy.team

    def reset(self, env: Any, seed: int, observations: dict[str, np.ndarray]) -> None:
        self._controller.reset(env, seed, observations)

    def act(self, env: Any, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return self._controller.act(env, observations)


class SB3Controller:
    """A saved PPO model (``model.zip`` + ``model.json``), acting deterministically on task observations."""

    def __init__(self, path: str | Path, name: str | None = None, deterministic: bool = True) -> None:
        import torch
        from stable_baselines3 import PPO

        torch.set_num_threads(1)  # tiny MLP: extra threads only spin against the env on a shared machine
        path = Path(path)
        self.model = PPO.load(path, device="cpu")
        meta_path = path.with_suffix(".json")
        self.meta: dict[str, Any] = json.loads(meta_path.read_text()) if meta_path.exists() else {}
        self.action_mode = self.meta.get("action_mode", "guided")
        run = path.parent.parent.name if path.parent.name == "checkpoints" else path.parent.name
        self.name = name or (f"ppo:{run}" if path.stem == "model" else f"ppo:{run}/{path.stem}")
        self.deterministic = deterministic

    def reset(self, env: Any, seed: int, observations: dict[str, np.ndarray]) -> None:
        pass

    def act(self, env: Any, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        batch = np.stack([observations[a] for a in env.agents])
        actions, _ = self.model.predict(batch, deterministic=self.deterministic)
        return {a: actions[i] for i, a in enumerate(env.agents)}


# Arena names of the scripted strategies: name -> (strategy, options of make_policy).
SCRIPTED: dict[str, tuple[str, dict[str, Any]]] = {
    "single_robot": ("single_robot", {}),
    "dead_reckoning": ("dead_reckoning", {}),
    "random": ("random", {}),
    "opposite_directions": ("opposite_directions", {}),
    "master_slaves_2": ("master_slaves", {"n_robots": 2}),
    "master_slaves_3": ("master_slaves", {"n_robots": 3}),
    "propagator": ("propagator", {}),
}


def scripted_names() -> list[str]:
    """Scripted strategies available in this checkout (empty without ``baselines``)."""
    try:
        import baselines  # noqa: F401
    except ImportError:
        return []
    return list(SCRIPTED)


def _team_on(scenario_name: str, team: str, n_robots: int | None) -> Team:
    return make_team(team, get_scenario(scenario_name), n_robots)


def make_controller(spec: str) -> Controller:
    """``random``, ``still``, ``route_follower``, ``scripted:<strategy>`` or a path to ``model.zip``.

    A suffix ``@<team>:<n>`` (e.g. ``route_follower@convoy:2``) picks the team it plays in
    (see :func:`coopnav_env.make_team`); the default is the strategy's own team or ``single``.
    """
    if "@" in spec and not spec.endswith(".zip"):
        base, team_spec = spec.split("@", 1)
        team, _, n = team_spec.partition(":")
        controller = make_controller(base)
        controller.name = spec
        controller.team = functools.partial(_team_on, team=team, n_robots=int(n) if n else None)  # type: ignore[attr-defined]
        return controller
    if spec == "random":
        return RandomController()
    if spec == "still":
        return still()
    if spec == "route_follower":
        return route_follower()
    if spec.startswith("scripted:"):
        name = spec.split(":", 1)[1]
        if name not in scripted_names():
            raise KeyError(f"unknown scripted strategy {name!r}; available: {scripted_names()}")
        strategy, options = SCRIPTED[name]
        return ScriptedController(name, strategy, **options)
    if spec.endswith(".zip"):
        return SB3Controller(spec)
    raise ValueError(f"unknown policy spec {spec!r}")
