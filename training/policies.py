"""Controllers the arena can run: learned (SB3), scripted baselines, random, never-moving.

Every controller follows :class:`coopnav_env.Controller`: it says which action mode
it speaks and maps a task env's observations to actions. Scripted strategies
(``baselines``) bring their own team (:class:`coopnav_env.Team`) and are adapted by
:class:`baselines.runner.PolicyController`.
"""

from __future__ import annotations

import functools
import json
import pickle
import re
from pathlib import Path
from typing import Any

import numpy as np

from coopnav_env import (
    ConstantController,
    Controller,
    InsideFollower,
    Relay,
    Team,
    get_scenario,
    make_team,
    route_follower,
    still,
)

__all__ = ["ConstantController", "Controller", "RandomController", "SB3Controller", "ScriptedController", "find_metadata",
           "find_vecnormalize", "make_controller"]


STOCHASTIC_SUFFIX = "~stochastic"  # after a model path: sample the policy's Gaussian (name suffix too)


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
    kind = "scripted"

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
    """A saved SB3 model (``model.zip`` or a checkpoint), acting on task observations.

    Deterministic by default (the Gaussian policy's mean). ``deterministic=False`` samples the Gaussian
    with a numpy Generator seeded by the episode's seed (never torch's global RNG), so a stochastic
    policy's episodes are as reproducible as a deterministic one's; recurrent policies act deterministically only.

    The task comes from ``model.json`` (:func:`find_metadata`): scenario, team, action mode,
    observation version, algorithm (default ``PPO``; any of ``stable_baselines3`` or ``sb3_contrib``,
    recurrent ones keep their hidden state over an episode). Saved ``VecNormalize`` statistics
    (:func:`find_vecnormalize`) normalize the observations as in training. A centralized-critic
    policy gets zeros for the state, which its actor never reads.

    Raises:
        FileNotFoundError: without a ``model.json``, or when it names ``VecNormalize`` statistics that are missing.
        ValueError: for an unknown algorithm.
    """

    kind = "learned"

    def __init__(self, path: str | Path, name: str | None = None, deterministic: bool = True,
                 meta: dict[str, Any] | None = None) -> None:
        import torch

        torch.set_num_threads(1)  # tiny MLP: extra threads only spin against the env on a shared machine
        path = Path(path)
        self.path = path
        self.meta: dict[str, Any] = meta if meta is not None else json.loads(find_metadata(path).read_text())
        self.algorithm = str(self.meta.get("algorithm", "PPO"))
        self.model = _algorithm(self.algorithm).load(path, device="cpu")
        self.action_mode = self.meta.get("action_mode", "guided")
        stats = find_vecnormalize(path, self.meta)
        self.normalizer: Any = None
        if stats is not None:
            with stats.open("rb") as handle:
                self.normalizer = pickle.load(handle)  # VecNormalize without its venv: normalize_obs needs only the stats
            self.normalizer.training = False
        run = path.parent.parent.name if path.parent.name == "checkpoints" else path.parent.name
        label = self.algorithm.lower()
        self.name = name or (f"{label}:{run}" if path.stem == "model" else f"{label}:{run}/{path.stem}")
        if not deterministic:
            self.name += STOCHASTIC_SUFFIX
            if not isinstance(getattr(self.model.policy, "log_std", None), torch.nn.Parameter):
                raise ValueError(f"{path}: stochastic scoring needs a Gaussian policy with a state-independent log_std "
                                 f"(a {type(self.model.policy).__name__} has none)")
        self.deterministic = deterministic
        self._rng = np.random.default_rng(0)
        self._hidden: Any = None
        self._starts: np.ndarray | None = None

    @property
    def task_kwargs(self) -> dict[str, Any]:
        """Task arguments beyond scenario, team and mode: the observation version (models without one in
        ``model.json`` predate version 1) and the mode's options (e.g. ``min_hold_s``)."""
        return {"observation_version": int(self.meta.get("observation_version", 0)), **self.meta.get("task_kwargs", {})}

    def check_task(self, task: Any) -> None:
        """Raise a ``ValueError`` naming the sizes when ``task``'s observations or actions do not fit the model."""
        space = self.model.observation_space
        expected = (space["obs"] if hasattr(space, "spaces") else space).shape
        agent = task.possible_agents[0]
        got = task.observation_space(agent).shape
        if expected != got:
            raise ValueError(
                f"{self.name}: the model expects observations of size {expected[0]}, the task {task.metadata['name']} "
                f"(team {task.team.name}, {len(task.possible_agents)} robots, observation_version "
                f"{task.observation_version}) gives size {got[0]}; record the model's observation_version in its model.json"
            )
        if self.model.action_space.shape != task.action_space(agent).shape:
            raise ValueError(f"{self.name}: the model acts with shape {self.model.action_space.shape}, "
                             f"the task's mode {task.action_mode!r} takes {task.action_space(agent).shape}")

    def reset(self, env: Any, seed: int, observations: dict[str, np.ndarray]) -> None:
        self._hidden, self._starts = None, np.ones(len(env.possible_agents), dtype=bool)
        self._rng = np.random.default_rng(seed)  # the episode's own draws for a stochastic policy

    def act(self, env: Any, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        from training.central_critic import actor_observation

        batch = actor_observation(self.model.observation_space, np.stack([observations[a] for a in env.agents]))
        if self.normalizer is not None:
            batch = self.normalizer.normalize_obs(batch)
        if self.deterministic:
            actions, self._hidden = self.model.predict(batch, state=self._hidden, episode_start=self._starts,
                                                       deterministic=True)
        else:
            actions = self._sample(batch)
        self._starts = np.zeros(len(env.agents), dtype=bool)
        return {a: actions[i] for i, a in enumerate(env.agents)}

    def _sample(self, batch: Any) -> np.ndarray:
        """The Gaussian's mean (unclipped, as in training) + std * N(0, 1) from the episode's Generator, clipped."""
        import torch

        policy = self.model.policy
        tensor, _ = policy.obs_to_tensor(batch)
        with torch.no_grad():
            mean = policy.get_distribution(tensor).distribution.mean.cpu().numpy()
        std = np.exp(policy.log_std.detach().cpu().numpy())
        space = self.model.action_space
        return np.clip(mean + std * self._rng.standard_normal(mean.shape), space.low, space.high)


def find_metadata(path: Path) -> Path:
    """``model.json`` of a saved model: beside it (``<stem>.json`` or ``model.json``) or, for a
    checkpoint in ``RUN/checkpoints/``, the run's ``RUN/model.json``.

    Raises:
        FileNotFoundError: naming every place looked at.
    """
    candidates = [path.with_suffix(".json"), path.parent / "model.json"]
    if path.parent.name == "checkpoints":
        candidates.append(path.parent.parent / "model.json")
    for candidate in candidates:
        if candidate.exists():
            return candidate
    looked = ", ".join(str(c) for c in dict.fromkeys(candidates))
    raise FileNotFoundError(f"no model.json for {path} (looked at {looked}); it names the task the model plays")


def find_vecnormalize(path: Path, meta: dict[str, Any]) -> Path | None:
    """The ``VecNormalize`` statistics saved with a model, or None if it was trained without.

    A checkpoint ``<prefix>_<steps>_steps.zip`` has ``<prefix>_vecnormalize_<steps>_steps.pkl`` beside it
    (SB3's ``CheckpointCallback``); a final model the file ``model.json`` names (``vecnormalize``).
    """
    match = re.fullmatch(r"(.+)_(\d+)_steps", path.stem)
    if match:
        candidate = path.with_name(f"{match[1]}_vecnormalize_{match[2]}_steps.pkl")
    else:
        candidate = path.with_name(meta.get("vecnormalize") or "vecnormalize.pkl")
    if candidate.exists():
        return candidate
    if meta.get("vecnormalize"):
        raise FileNotFoundError(f"{path} was trained with VecNormalize but its statistics {candidate} are missing")
    return None


def _algorithm(name: str) -> Any:
    """The SB3 algorithm class called ``name`` (``stable_baselines3``, then ``sb3_contrib``)."""
    import stable_baselines3

    modules = [stable_baselines3]
    try:
        import sb3_contrib

        modules.append(sb3_contrib)
    except ImportError:
        pass
    for module in modules:
        algorithm = getattr(module, name, None)
        if isinstance(algorithm, type) and hasattr(algorithm, "load"):
            return algorithm
    raise ValueError(f"unknown SB3 algorithm {name!r} in model.json (stable_baselines3 and sb3_contrib have none)")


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
    """``random``, ``still``, ``route_follower``, ``inside_follower:<offset m>``, ``relay:<offset m>[:<handoff>]``,
    ``scripted:<strategy>`` or a path to ``model.zip``.

    A model path ending in ``~stochastic`` (``runs/x/model.zip~stochastic``) samples its Gaussian
    (:class:`SB3Controller` with ``deterministic=False``). A suffix ``@<team>:<n>`` (e.g.
    ``route_follower@convoy:2``) picks the team it plays in (see :func:`coopnav_env.make_team`); the default
    is the strategy's own team or ``single``.
    """
    if "@" in spec and not spec.endswith((".zip", ".zip" + STOCHASTIC_SUFFIX)):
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
    if spec.startswith("inside_follower:"):
        return InsideFollower(float(spec.split(":", 1)[1]))
    if spec.startswith("relay:"):
        return Relay(*(float(v) for v in spec.split(":")[1:3]))
    if spec.startswith("scripted:"):
        name = spec.split(":", 1)[1]
        if name not in scripted_names():
            raise KeyError(f"unknown scripted strategy {name!r}; available: {scripted_names()}")
        strategy, options = SCRIPTED[name]
        return ScriptedController(name, strategy, **options)
    if spec.endswith(".zip"):
        return SB3Controller(spec)
    if spec.endswith(".zip" + STOCHASTIC_SUFFIX):
        return SB3Controller(spec[: -len(STOCHASTIC_SUFFIX)], deterministic=False)
    raise ValueError(f"unknown policy spec {spec!r}")
