"""Behaviour cloning of a reference controller into a PPO policy: the kickstart of the relay teams.

DAgger (Ross, Gordon and Bagnell 2011) with noise injection: round 0 drives the teacher's actions plus
Gaussian noise (``noise_std``), later rounds the student's own mean actions plus noise, so the data covers
the states the student reaches when it errs. Every visited observation is labelled with the teacher's
action for it, and the policy's Gaussian mean is fitted to all labels so far by mean squared error.

The value head is fitted at the same time, to the discounted returns of the rollouts in the units PPO
sees (``VecNormalize``'s scaled rewards, with its statistics at fitting time): PPO's first updates then
start from a critic that knows what the teacher's behaviour earns, not from random advantages that would
undo the clone. Samples whose return the rollout cannot see to an episode's end within ``3 / (1 - gamma)``
steps are left out of the value fit.

A teacher maps the task's raw observations ``(B, D)`` (each robot's own, never ground truth) to actions
``(B, A)``: :func:`relay_teacher` is the relay of :mod:`coopnav_env.tasks.relay`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from coopnav_env import relay_actions
from coopnav_env.tasks.relay import inside_signs, relay_slices

Teacher = Callable[[np.ndarray], np.ndarray]
IMITATION_TEACHERS = ("relay",)


@dataclass
class CloneReport:
    """What cloning did: samples, and how closely the student's mean action follows the teacher's."""

    teacher: str
    rounds: int
    steps_per_round: int
    noise_std: float
    epochs: int
    samples: int
    action_mse: list[float]  # after each round's fit, on all labels so far
    speed_sign_agreement: float  # share of labels where the student's speed action has the teacher's sign
    value_samples: int

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def relay_teacher(venv: Any, handoff: float = 1.0) -> Teacher:
    """The relay on the venv's task (its offset is the task's ``max_offset_m``: ``a_offset = +-1``).

    Raises:
        ValueError: for a task whose observation has no estimated laps (version < 2).
    """
    slices = relay_slices(venv.get_attr("observation_layout")[0])
    signs = inside_signs(venv.get_attr("team")[0].paths)
    return lambda raw: relay_actions(raw, slices, signs, handoff)


def _own(observations: Any) -> np.ndarray:
    """The robots' own observations: the ``obs`` entry of a centralized critic's ``Dict`` observation."""
    return np.asarray(observations["obs"] if isinstance(observations, dict) else observations)


def _stack(batches: list[Any]) -> Any:
    if isinstance(batches[0], dict):
        return {key: np.concatenate([b[key] for b in batches]) for key in batches[0]}
    return np.concatenate(batches)


def _rows(observations: Any, index: np.ndarray) -> Any:
    if isinstance(observations, dict):
        return {key: torch.as_tensor(value[index]) for key, value in observations.items()}
    return torch.as_tensor(observations[index])


def discounted_returns(rewards: np.ndarray, dones: np.ndarray, gamma: float, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Per slot, the discounted return of each step ``(T, S)`` and whether it is seen to an end ``(T, S)``.

    ``dones[t]``: the episode ended with step t (SB3's convention). A return is *seen* when an episode ends
    at or after its step, or at least ``horizon`` steps of the rollout follow it; the others are cut short
    by the rollout's end.
    """
    returns = np.zeros(rewards.shape)
    seen = np.zeros(rewards.shape, dtype=bool)
    running = np.zeros(rewards.shape[1])
    ended = np.zeros(rewards.shape[1], dtype=bool)
    steps = len(rewards)
    for t in range(steps - 1, -1, -1):
        running = rewards[t] + gamma * np.where(dones[t], 0.0, running)
        ended |= dones[t]
        returns[t] = running
        seen[t] = ended | (steps - t >= horizon)
    return returns, seen


def clone(model: PPO, teacher: Teacher, name: str, steps_per_round: int, rounds: int = 2, epochs: int = 10,
          noise_std: float = 0.2, seed: int = 0, learning_rate: float = 1e-3, batch_size: int = 1024) -> CloneReport:
    """Fit ``model``'s policy to ``teacher`` on its own env (DAgger, see the module docstring).

    Args:
        steps_per_round: vector steps per round (each gives ``num_envs`` samples).
        rounds: 1: the teacher's rollouts only; more: the student drives from round 1 on.
        epochs: passes over all labels after each round.
        noise_std: Gaussian noise on the driven actions (the labels stay clean).
        seed: the noise's and the minibatches' Generator.

    Raises:
        ValueError: for a non-positive ``steps_per_round``, ``rounds`` or ``epochs``, or a negative ``noise_std``.
    """
    for label, value in (("steps_per_round", steps_per_round), ("rounds", rounds), ("epochs", epochs)):
        if value < 1:
            raise ValueError(f"{label} must be >= 1, got {value}")
    if not noise_std >= 0:
        raise ValueError(f"noise_std must be >= 0, got {noise_std!r}")
    venv = model.get_env()
    assert venv is not None
    normalizer = venv if isinstance(venv, VecNormalize) else None
    rng = np.random.default_rng(seed)
    policy: Any = model.policy
    optimizer = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    horizon = int(3 / (1 - model.gamma))
    raw_all: list[Any] = []
    labels_all: list[np.ndarray] = []
    rollouts: list[tuple[np.ndarray, np.ndarray]] = []  # each round's raw rewards and dones (T, S)
    mse: list[float] = []
    observations: Any = venv.reset()
    for round_index in range(rounds):
        raws, labels, rewards, dones, observations = _rollout(venv, normalizer, policy, teacher, observations,
                                                              steps_per_round, round_index == 0, noise_std, rng)
        raw_all += raws
        labels_all += labels
        rollouts.append((rewards, dones))
        value_rows = [discounted_returns(_scaled(normalizer, r), d, model.gamma, horizon) for r, d in rollouts]
        labels_flat = np.concatenate(labels_all)
        mean = _fit(policy, optimizer, _normalized(normalizer, _stack(raw_all)), labels_flat,
                    np.concatenate([v[0] for v in value_rows]).reshape(-1),
                    np.concatenate([v[1] for v in value_rows]).reshape(-1), epochs, batch_size, rng)
        mse.append(float(np.mean((mean - labels_flat) ** 2)))
    agreement = float(np.mean(np.sign(mean[:, 0]) == np.sign(labels_flat[:, 0])))
    seen = sum(int(v[1].sum()) for v in value_rows)
    return CloneReport(name, rounds, steps_per_round, noise_std, epochs, len(labels_flat), mse, agreement, seen)


def _rollout(venv: Any, normalizer: VecNormalize | None, policy: Any, teacher: Teacher, observations: Any, steps: int,
             teacher_drives: bool, noise_std: float, rng: np.random.Generator) -> tuple[list[Any], list[np.ndarray],
                                                                                         np.ndarray, np.ndarray, Any]:
    """``steps`` vector steps driven by the teacher or the student (mean action) plus noise, labelled by the teacher.

    Returns the raw observations and labels per step, the raw rewards and dones ``(T, S)`` and the last observations.
    """
    space: Any = venv.action_space
    raws, labels, rewards, dones = [], [], [], []
    for _ in range(steps):
        raw = normalizer.get_original_obs() if normalizer is not None else observations
        target = teacher(_own(raw))
        if teacher_drives:
            driven = target
        else:
            with torch.no_grad():
                driven = policy.get_distribution(policy.obs_to_tensor(observations)[0]).distribution.mean.numpy()
        action = np.clip(driven + noise_std * rng.standard_normal(target.shape), space.low, space.high)
        observations, reward, done, _ = venv.step(action.astype(np.float32))
        raws.append(_copy(raw))
        labels.append(target)
        rewards.append(normalizer.get_original_reward() if normalizer is not None else reward)
        dones.append(done)
    return raws, labels, np.array(rewards, dtype=np.float64), np.array(dones, dtype=bool), observations


def _copy(raw: Any) -> Any:
    return {k: np.array(v) for k, v in raw.items()} if isinstance(raw, dict) else np.array(raw)


def _normalized(normalizer: VecNormalize | None, raw: Any) -> Any:
    """Observations as the policy sees them: with ``VecNormalize``, scaled by its statistics now."""
    return normalizer.normalize_obs(raw) if normalizer is not None else raw


def _scaled(normalizer: VecNormalize | None, rewards: np.ndarray) -> np.ndarray:
    """Rewards as PPO sees them: with ``VecNormalize``, scaled (and clipped) by its statistics now."""
    return normalizer.normalize_reward(rewards) if normalizer is not None else rewards


def _fit(policy: Any, optimizer: torch.optim.Optimizer, inputs: Any, labels: np.ndarray, returns: np.ndarray,
         seen: np.ndarray, epochs: int, batch_size: int, rng: np.random.Generator) -> np.ndarray:
    """Minibatch Adam on the action MSE plus half the value MSE (seen returns only); the fitted mean actions."""
    targets = torch.as_tensor(labels, dtype=torch.float32)
    value_targets = torch.as_tensor(returns, dtype=torch.float32)
    value_mask = torch.as_tensor(seen)
    n = len(labels)
    for _ in range(epochs):
        order = rng.permutation(n)
        for start in range(0, n, batch_size):
            index = order[start : start + batch_size]
            batch = _rows(inputs, index)
            mean = policy.get_distribution(batch).distribution.mean
            loss = ((mean - targets[index]) ** 2).mean()
            mask = value_mask[index]
            if mask.any():
                values = policy.predict_values(batch).squeeze(-1)
                loss = loss + 0.5 * ((values - value_targets[index]) ** 2)[mask].mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    with torch.no_grad():
        return np.asarray(policy.get_distribution(_rows(inputs, np.arange(n))).distribution.mean.numpy())
