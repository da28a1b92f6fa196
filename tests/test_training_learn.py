"""PPO on the task: same seed -> same weights, and a learning signal on tiny_loop (< 2 min)."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from coopnav_env import CoopNavTaskEnv
from training.arena import episode_metrics
from training.train import make_model

EVAL_SEEDS = (100_000, 100_001, 100_002)  # held out: training resets use seeds 0, 1 and the derived stream


def _params(model) -> list[np.ndarray]:
    return [p.detach().numpy().copy() for p in model.policy.parameters()]


def test_same_seed_gives_same_weights_after_short_run() -> None:
    runs = []
    for seed in (5, 5, 6):
        model = make_model("tiny_loop", "guided", n_envs=2, seed=seed, n_steps=64, batch_size=64, n_epochs=2)
        model.learn(256)
        runs.append(_params(model))
    assert all(np.array_equal(a, b) for a, b in zip(runs[0], runs[1], strict=True))
    assert not all(np.array_equal(a, b) for a, b in zip(runs[0], runs[2], strict=True))


class _Deterministic:
    name, action_mode = "ppo", "guided"

    def __init__(self, model) -> None:
        self.model = model

    def reset(self, env, seed, observations) -> None:
        pass

    def act(self, env, observations):
        batch = np.stack([observations[a] for a in env.agents])
        actions, _ = self.model.predict(batch, deterministic=True)
        return {a: actions[i] for i, a in enumerate(env.agents)}


def _mean_return(model) -> float:
    task = CoopNavTaskEnv("tiny_loop", team="single", action_mode="guided")
    return float(np.mean([episode_metrics(task, _Deterministic(model), seed)["return"] for seed in EVAL_SEEDS]))


@pytest.mark.slow
def test_short_training_beats_untrained_policy() -> None:
    start = time.process_time()  # CPU time: wall time on a shared 2-core machine depends on the neighbours
    model = make_model("tiny_loop", "guided", n_envs=2, seed=0)
    untrained = _mean_return(model)
    model.learn(16_384)
    trained = _mean_return(model)
    assert time.process_time() - start < 120
    # Untrained: mean action 0 = half speed, the loop is not closed in 30 s (charged); trained: closes it.
    print(f"untrained {untrained:.1f} trained {trained:.1f}")
    assert trained > untrained + 20, (untrained, trained)
