"""Controllers the arena can run: learned (SB3), scripted baselines, random, never-moving.

A controller says which action mode it speaks and maps the task's raw
observations to actions. Scripted strategies (``baselines``, issue 3) follow
the baseline interface ``reset()`` / ``act(observations) -> actions`` in the
direct mode and are wrapped by :class:`ScriptedController`.
"""

from __future__ import annotations

import functools
import importlib
import json
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from training.task import CoopNavTask


class Controller(Protocol):
    name: str
    action_mode: str

    def reset(self, task: CoopNavTask, seed: int, observations: dict[str, np.ndarray]) -> None: ...

    def act(self, task: CoopNavTask, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]: ...


class ConstantController:
    """The same action for every robot, e.g. guided ``[1, 0]`` (follow the route at full speed)."""

    def __init__(self, name: str, action: tuple[float, float], action_mode: str) -> None:
        self.name, self.action_mode = name, action_mode
        self._action = np.asarray(action, dtype=np.float64)

    def reset(self, task: CoopNavTask, seed: int, observations: dict[str, np.ndarray]) -> None:
        pass

    def act(self, task: CoopNavTask, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: self._action.copy() for a in task.agents}


class RandomController:
    """Uniform random direct actions from a Generator seeded per episode."""

    name = "random"
    action_mode = "direct"

    def reset(self, task: CoopNavTask, seed: int, observations: dict[str, np.ndarray]) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, task: CoopNavTask, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: self._rng.uniform(-1.0, 1.0, 2) for a in task.agents}


class ScriptedController:
    """A scripted baseline (``baselines``): it brings its own team, fusion rules and time budget.

    ``team(scenario_name)`` builds the baseline for that world and the task
    scenario from it (its reference paths; its ``tracked`` robots must close
    their loops); ``reset`` runs the baseline's ``configure(env)`` and ``reset``.
    """

    action_mode = "direct"

    def __init__(self, name: str, factory: Any) -> None:
        self.name, self._factory = name, factory
        self._policy: Any = None

    def team(self, scenario_name: str) -> Any:
        from training.scripted import scenario_from_policy

        self._policy = self._factory(scenario_name)
        return scenario_from_policy(scenario_name, self._policy)

    def reset(self, task: CoopNavTask, seed: int, observations: dict[str, np.ndarray]) -> None:
        self._policy.configure(task.env)
        self._policy.reset(observations)

    def act(self, task: CoopNavTask, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        actions = self._policy.act(observations)
        return {a: np.asarray(actions[a], dtype=np.float64) for a in task.agents}


class SB3Controller:
    """A saved PPO model (``model.zip`` + ``model.json``), acting deterministically on task features."""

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

    def reset(self, task: CoopNavTask, seed: int, observations: dict[str, np.ndarray]) -> None:
        pass

    def act(self, task: CoopNavTask, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        features = task.features(observations)
        batch = np.stack([features[a] for a in task.agents])
        actions, _ = self.model.predict(batch, deterministic=self.deterministic)
        return {a: actions[i] for i, a in enumerate(task.agents)}


def _team_scenario(scenario_name: str, team: str, n_robots: int | None) -> Any:
    from training.scenarios import get_scenario

    return get_scenario(scenario_name, n_robots=n_robots, team=team)


def scripted_factories() -> dict[str, Any]:
    """Scripted strategies available in this checkout, name -> ``factory(task)`` (empty without ``baselines``)."""
    try:
        adapter = importlib.import_module("training.scripted")
    except ImportError:
        return {}
    return dict(adapter.FACTORIES)


def make_controller(spec: str) -> Controller:
    """``random``, ``still``, ``route_follower``, ``scripted:<strategy>`` or a path to ``model.zip``.

    A suffix ``@<team>:<n>`` (e.g. ``route_follower@convoy:2``) picks the team it plays in
    (see :func:`training.scenarios.get_scenario`); the default is the strategy's own team or ``single``.
    """
    if "@" in spec and not spec.endswith(".zip"):
        base, team_spec = spec.split("@", 1)
        team, _, n = team_spec.partition(":")
        controller = make_controller(base)
        controller.name = spec
        controller.team = functools.partial(_team_scenario, team=team, n_robots=int(n) if n else None)  # type: ignore[attr-defined]
        return controller
    if spec == "random":
        return RandomController()
    if spec == "still":
        return ConstantController("still", (0.0, 0.0), "direct")
    if spec == "route_follower":
        return ConstantController("route_follower", (1.0, 0.0), "guided")
    if spec.startswith("scripted:"):
        name = spec.split(":", 1)[1]
        factories = scripted_factories()
        if name not in factories:
            raise KeyError(f"unknown scripted strategy {name!r}; available: {sorted(factories)}")
        return ScriptedController(name, factories[name])
    if spec.endswith(".zip"):
        return SB3Controller(spec)
    raise ValueError(f"unknown policy spec {spec!r}")
