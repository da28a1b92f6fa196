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


def test_central_critic_actor_is_blind_to_the_state() -> None:
    import torch

    model = make_model("tiny_loop", "guided_hold", n_envs=1, seed=0, n_robots=2, critic="central", n_steps=64, batch_size=64)
    policy = model.policy
    space = model.observation_space
    obs_dim, state_dim = space["obs"].shape[0], space["state"].shape[0]
    assert policy.mlp_extractor.policy_net[0].in_features == obs_dim  # the actor's input has no room for the state
    assert policy.mlp_extractor.value_net[0].in_features == obs_dim + state_dim
    rng = np.random.default_rng(0)
    obs = torch.as_tensor(rng.uniform(-1, 1, (4, obs_dim)), dtype=torch.float32)
    state = torch.tensor(rng.uniform(-1, 1, (4, state_dim)), dtype=torch.float32, requires_grad=True)
    other = torch.as_tensor(rng.uniform(-1, 1, (4, state_dim)), dtype=torch.float32)
    mean = policy.get_distribution({"obs": obs, "state": state}).distribution.mean
    assert torch.equal(mean, policy.get_distribution({"obs": obs, "state": other}).distribution.mean)
    (grad,) = torch.autograd.grad(mean.sum(), state, allow_unused=True)
    assert grad is None or not grad.any()  # no path from the state to an action
    values = policy.predict_values({"obs": obs, "state": state})
    assert not torch.allclose(values, policy.predict_values({"obs": obs, "state": other}))  # the critic reads it
    model.learn(128)  # trains end to end on the Dict observation


def test_central_state_slots_carry_the_task_state() -> None:
    from training.vec_env import MultiAgentVecEnv

    venv = MultiAgentVecEnv({"scenario": "tiny_loop", "team": "convoy", "n_robots": 2, "max_cycles": 3}, n_copies=2,
                            central_state=True)
    venv.seed(0)
    obs = venv.reset()
    states = venv.env_method("state")
    np.testing.assert_array_equal(obs["state"], np.stack(states))  # each slot: its copy's state
    np.testing.assert_array_equal(obs["state"][0], obs["state"][1])
    for _ in range(3):
        obs, _, dones, infos = venv.step(np.zeros((4, 2)))
    assert dones.all() and set(infos[0]["terminal_observation"]) == {"obs", "state"}


def test_team_metrics_once_per_team_episode_match_the_arena() -> None:
    from coopnav_env import route_follower
    from training.vec_env import TaskRunner

    runner = TaskRunner({"scenario": "tiny_loop", "team": "convoy", "n_robots": 2, "action_mode": "guided"})
    runner.reset(100_000)
    for _ in range(400):
        _, _, done, infos = runner.step(np.tile([1.0, 0.0], (2, 1)))
        if done[0]:
            break
    assert done[0] and "team_episode" in infos[0] and "team_episode" not in infos[1]
    task = CoopNavTaskEnv("tiny_loop", team="convoy", n_robots=2, action_mode="guided")
    expected = episode_metrics(task, route_follower(), 100_000)
    got = infos[0]["team_episode"]
    assert got["loop_time_s"] > 0 and got["route_completion"] == 1.0
    assert got == pytest.approx(expected)


def test_tensorboard_has_team_metrics_and_the_bar_counts_agent_steps(tmp_path) -> None:
    from stable_baselines3.common.callbacks import CallbackList
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from training.metrics import AgentStepProgressBar, TeamMetricsCallback

    model = make_model("tiny_loop", "guided", n_envs=1, seed=0, n_robots=2, tensorboard_log=str(tmp_path),
                       task_overrides={"max_cycles": 40}, n_steps=64, batch_size=64)
    bar, metrics = AgentStepProgressBar(), TeamMetricsCallback()
    model.learn(200, callback=CallbackList([bar, metrics]), tb_log_name="ppo")  # 2 rollouts of 2 x 64 agent-steps
    assert model.num_timesteps == bar.pbar.n == bar.pbar.total == 256
    assert metrics.episodes == 3  # 128 team steps, 40 per episode: 3 team episodes, not 6 robot episodes
    (events,) = tmp_path.rglob("events.out.tfevents.*")
    accumulator = EventAccumulator(str(events))
    accumulator.Reload()
    tags = set(accumulator.Tags()["scalars"])
    assert {"team/mean_error_m", "team/max_error_m", "team/route_completion", "team/collisions", "team/return",
            "team/episodes"} <= tags
    assert "team/loop_time_s" not in tags  # no loop closes in 4 s; a NaN is never logged
    mean = accumulator.Scalars("team/mean_error_m")[-1].value
    peak = accumulator.Scalars("team/max_error_m")[-1].value
    assert 0 < mean < peak and accumulator.Scalars("team/episodes")[-1].value == 3
