"""The longest standstill (``max_wait_s``) of the guided modes: a waiting robot cannot stall for good.

The rule the learned teams act under (docs/training.md): after ``max_wait_s`` standing still (a stop below
``STOP_FRACTION`` or a hold) a robot drives at full speed for a third of it, then may stop again. It is part
of the task, recorded in ``model.json`` and rebuilt by the arena.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from coopnav_env.sim.vector_env import env_seed
from coopnav_env.tasks import tiny_loop_v0
from coopnav_env.tasks.batch_task import RELEASE_FRACTION

FAST = {"filter": {"n_particles": 64}, "sensors": {"n_rays": 16}}
STOP, GO = np.array([-1.0, 0.0]), np.array([1.0, 0.0])


def _speeds(mode: str, action: np.ndarray, steps: int, **kwargs) -> np.ndarray:
    """Robot 0's commanded speed per step while it asks for ``action`` and robot 1 drives."""
    env = tiny_loop_v0.parallel_env(n_robots=2, action_mode=mode, max_cycles=400, **FAST, **kwargs)
    env.reset(seed=3)
    go = np.append(GO, -1.0) if mode == "guided_hold" else GO
    speeds = []
    for _ in range(steps):
        env.step({"robot_0": action, "robot_1": go})
        speeds.append(env.core.broadcast[0, 0, 0])  # what robot 0 commanded (and tells its teammates)
        assert env.agents, "the episode must not end in this test"
    return np.array(speeds)


def test_a_robot_that_stops_for_good_is_released_after_the_longest_wait() -> None:
    # 1 s wait = 10 steps at dt 0.1 s, then ceil(10 / 3) = 4 steps at full speed, then stopped again.
    moving = _speeds("guided", STOP, 40, max_wait_s=1.0, min_hold_s=0.5) > 0
    pattern = [False] * 10 + [True] * 4
    assert pytest.approx(1 / 3) == RELEASE_FRACTION
    assert moving.tolist() == (pattern * 3)[:40]
    assert not (_speeds("guided", STOP, 40) > 0).any()  # without the limit (default) it never moves


def test_a_chained_hold_ends_at_the_longest_wait_and_no_hold_starts_while_released() -> None:
    env = tiny_loop_v0.parallel_env(n_robots=2, action_mode="guided_hold", max_cycles=400, min_hold_s=0.5, max_wait_s=1.5,
                                    **FAST)
    obs, _ = env.reset(seed=4)
    part = env.observation_layout.slices["hold"]
    held, moving = [], []
    for _ in range(40):
        obs, *_ = env.step({"robot_0": np.array([1.0, 0.0, 1.0]), "robot_1": np.array([1.0, 0.0, -1.0])})
        held.append(bool(obs["robot_0"][part][0]))
        moving.append(bool(env.core.broadcast[0, 0, 0] > 0))
    # Holds of 5 steps chain for 15 steps (the longest wait), then 5 steps at full speed, not holding.
    assert held == ([True] * 15 + [False] * 5) * 2
    assert moving == ([False] * 15 + [True] * 5) * 2


def test_short_stops_and_crawling_do_not_count_and_bad_limits_are_named() -> None:
    # Stopping 9 of every 10 steps never reaches a 10-step wait: the rule leaves such a robot alone.
    env = tiny_loop_v0.parallel_env(n_robots=2, action_mode="guided", max_cycles=400, max_wait_s=1.0, min_hold_s=0.5, **FAST)
    env.reset(seed=5)
    for step in range(40):
        env.step({"robot_0": GO if step % 10 == 9 else STOP, "robot_1": GO})
        assert (env.core.broadcast[0, 0, 0] > 0) == (step % 10 == 9)
    crawl = np.array([-0.85, 0.0])  # 7.5 % of full speed: a crawl, not a wait
    assert (_speeds("guided", crawl, 30, max_wait_s=1.0, min_hold_s=0.5) > 0).all()
    with pytest.raises(ValueError, match=r"max_wait_s must be None or a finite time >= min_hold_s \(3.0 s\)"):
        tiny_loop_v0.parallel_env(n_robots=2, max_wait_s=2.0)
    with pytest.raises(ValueError, match="max_wait_s must be None"):
        tiny_loop_v0.parallel_env(n_robots=2, max_wait_s=float("inf"))


def test_the_vector_task_env_applies_the_same_rule() -> None:
    rng = np.random.default_rng(2)
    actions = np.where(rng.random((90, 2, 2, 3)) < 0.8, -1.0, 1.0)  # mostly stops and holds: long waits, releases
    actions[..., 2] = -actions[..., 2]
    kwargs = {"n_robots": 2, "action_mode": "guided_hold", "max_wait_s": 3.0, "max_cycles": 400, **FAST}
    vector = tiny_loop_v0.vector_env(2, **kwargs)
    batch, _ = vector.reset(seed=6)
    singles = [tiny_loop_v0.parallel_env(**kwargs) for _ in range(2)]
    for k, single in enumerate(singles):
        first, _ = single.reset(seed=env_seed(6, k))
        np.testing.assert_array_equal(batch[k], np.stack([first[a] for a in single.possible_agents]))
    released = 0
    for step in actions:
        batch, *_ = vector.step(step)
        released += int((vector.core.release_left > 0).sum())
        for k, single in enumerate(singles):
            obs, *_ = single.step(dict(zip(single.possible_agents, step[k], strict=True)))
            np.testing.assert_array_equal(batch[k], np.stack([obs[a] for a in single.possible_agents]))
    assert released > 0  # the rule acted


def test_training_records_the_rule_and_the_arena_rebuilds_it(tmp_path) -> None:
    pytest.importorskip("stable_baselines3")
    from training import arena, train
    from training.policies import make_controller

    out = tmp_path / "run"
    common = ["--scenario", "tiny_loop", "--n-robots", "2", "--action-mode", "guided", "--max-wait-s", "4",
              "--timesteps", "128", "--n-envs", "1", "--n-steps", "64", "--no-progress-bar"]
    train.main([*common, "--gamma", "0.99", "--out", str(out)])
    meta = json.loads((out / "model.json").read_text())
    assert meta["task_kwargs"] == {"max_wait_s": 4.0} and meta["ppo"]["gamma"] == 0.99
    task = arena.task_for(make_controller(str(out / "model.zip")), "tiny_loop")
    assert task is not None and task.core.max_wait_steps == 40 and task.core.release_steps == 14
    # A continuation keeps the saved discount unless --gamma changes it (the rollout buffer's too).
    kept = train.make_model("tiny_loop", "guided", 1, 0, 2, init_from=out / "model.zip")
    changed = train.make_model("tiny_loop", "guided", 1, 0, 2, init_from=out / "model.zip", gamma=0.999)
    assert kept.gamma == 0.99 and changed.gamma == 0.999 and changed.rollout_buffer.gamma == 0.999
