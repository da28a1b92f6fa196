"""Stochastic scoring of a saved model: the Gaussian sampled with the episode's numpy Generator, never torch's RNG."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from training import arena  # noqa: E402
from training.policies import STOCHASTIC_SUFFIX, SB3Controller, make_controller  # noqa: E402

MODEL = Path(__file__).resolve().parents[1] / "models" / "short_loop_guided3" / "model.zip"


def _actions(controller: SB3Controller, seed: int, steps: int = 5) -> np.ndarray:
    task = arena.task_for(controller, "short_loop")
    assert task is not None
    obs, _ = task.reset(seed=seed)
    controller.reset(task, seed, obs)
    out = []
    for _ in range(steps):
        actions = controller.act(task, obs)
        out.append(np.stack([actions[a] for a in task.agents]))
        obs, *_ = task.step(actions)
    return np.array(out)


def test_stochastic_actions_come_from_the_episode_seed_and_leave_torch_alone() -> None:
    stochastic = make_controller(f"{MODEL}{STOCHASTIC_SUFFIX}")
    assert isinstance(stochastic, SB3Controller) and not stochastic.deterministic
    assert stochastic.name == "ppo:short_loop_guided3~stochastic"
    torch_state = torch.random.get_rng_state()
    first, again, other = _actions(stochastic, 200_050), _actions(stochastic, 200_050), _actions(stochastic, 200_051)
    assert torch.equal(torch.random.get_rng_state(), torch_state)  # torch's global RNG never drawn from
    np.testing.assert_array_equal(first, again)  # the same episode seed: the same draws
    assert not np.array_equal(first[0], other[0])
    mean = _actions(SB3Controller(MODEL), 200_050, steps=1)[0]
    std = np.exp(stochastic.model.policy.log_std.detach().numpy())
    assert np.all(np.abs(first[0] - mean) <= np.maximum(5 * std, 1e-6))  # the deterministic mean plus noise of its scale
    assert not np.allclose(first[0], mean)
    assert np.all(np.abs(first) <= 1.0)


def test_stochastic_scoring_is_refused_without_a_gaussian(monkeypatch: pytest.MonkeyPatch) -> None:
    model = SB3Controller(MODEL).model
    monkeypatch.setattr(model.policy, "log_std", None)  # e.g. a squashed or state-dependent distribution
    monkeypatch.setattr("training.policies._algorithm", lambda name: type("Loader", (), {"load": lambda path, device: model}))
    with pytest.raises(ValueError, match="stochastic scoring needs a Gaussian policy"):
        SB3Controller(MODEL, deterministic=False)
