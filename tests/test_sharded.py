"""vector_env(..., workers=W): the envs split across processes give the one-process batch's numbers bit for bit."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest

import coopnav_env
from coopnav_env.config import ConfigError
from coopnav_env.sim.gym_vector import SlotVectorEnv
from coopnav_env.sim.sharded import ShardedVectorEnv, WorkerError, merge_steps, shard_sizes
from coopnav_env.tasks import short_loop_v0
from training.batched_vec_env import BatchedVecEnv

# Short episodes: the run crosses autoresets, and envs of different shards end on different steps.
CONFIG = {"n_robots": 3, "max_cycles": 12, "filter": {"n_particles": 64}, "sensors": {"n_rays": 8}}
STEPS = 30


def flat_infos(infos: dict[str, Any], prefix: str = "") -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for key, value in infos.items():
        if isinstance(value, dict):
            out.update(flat_infos(value, f"{prefix}{key}/"))
        else:
            out[prefix + key] = np.asarray(value)
    return out


def trajectory(env: Any, actions: np.ndarray, seed: int) -> list[dict[str, np.ndarray]]:
    """Every output of reset and of each step, as named arrays."""
    obs, infos = env.reset(seed=seed)
    records = [{"obs": obs, **flat_infos(infos)}]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # some actions lie outside [-1, 1] (clipped)
        for step_actions in actions:
            obs, rewards, terminations, truncations, infos = env.step(step_actions)
            records.append({"obs": obs, "rewards": rewards, "terminations": terminations, "truncations": truncations,
                            **flat_infos(infos)})
    env.close()
    return records


def assert_same(expected: list[dict[str, np.ndarray]], actual: list[dict[str, np.ndarray]]) -> None:
    assert len(expected) == len(actual)
    for t, (a, b) in enumerate(zip(expected, actual, strict=True)):
        assert a.keys() == b.keys(), f"step {t}: keys {sorted(a.keys() ^ b.keys())}"
        for key in a:
            assert a[key].shape == b[key].shape and a[key].dtype == b[key].dtype, f"step {t}: {key}"
            assert np.array_equal(a[key], b[key], equal_nan=True), f"step {t}: {key} differs"


def test_shard_sizes_are_contiguous_and_even() -> None:
    assert shard_sizes(7, 3) == [3, 2, 2]
    assert shard_sizes(4, 4) == [1, 1, 1, 1]
    with pytest.raises(ValueError, match="workers=3 exceeds n_envs=2"):
        shard_sizes(2, 3)
    with pytest.raises(ValueError, match="workers must be an int >= 1"):
        shard_sizes(4, 0)


def test_any_worker_count_gives_the_one_process_batch_bit_for_bit() -> None:
    n_envs = 5
    actions = np.random.default_rng(4).uniform(-1.3, 1.3, (STEPS, n_envs, 3, 2))
    expected = trajectory(coopnav_env.vector_env(n_envs, **CONFIG), actions, seed=11)
    assert sum("final_observation" in record for record in expected) >= 2  # autoresets happened
    import numba

    threads = numba.get_num_threads()
    for workers in (2, 3):
        sharded = coopnav_env.vector_env(n_envs, workers=workers, **CONFIG)
        assert isinstance(sharded, ShardedVectorEnv) and sharded.shard_sizes == shard_sizes(n_envs, workers)
        assert sharded.observation_space.shape == (n_envs, 3, sharded.single_observation_space.shape[0])
        assert_same(expected, trajectory(sharded, actions, seed=11))
        # Shard 0 stepped in this process, on one numba thread while it did, and its processes are W - 1.
        assert sum(process is not None for process in sharded._processes) == workers - 1
        assert numba.get_num_threads() == threads


def test_shards_where_no_env_ended_fill_the_final_rows_with_their_current_step() -> None:
    # A task's envs end on their own steps; the one-process batch then gives every row a final observation
    # (the current one where the env did not end). Two shards of one env each, only the second ended.
    def part(value: float, ended: bool) -> tuple:
        obs = np.full((1, 2, 3), value, dtype=np.float32)
        infos: dict[str, Any] = {"position_error": np.full((1, 2), value)}
        if ended:
            infos = {**infos, "final_observation": obs + 10, "final_info": {"position_error": np.full((1, 2), value + 10)}}
        infos["_final"] = np.array([ended])
        return obs, np.zeros((1, 2)), np.zeros((1, 2), bool), np.full((1, 2), ended), infos

    observations, _, _, truncations, infos = merge_steps([part(1.0, False), part(2.0, True)])
    assert observations[:, 0, 0].tolist() == [1.0, 2.0] and truncations.tolist() == [[False, False], [True, True]]
    assert infos["final_observation"][:, 0, 0].tolist() == [1.0, 12.0]
    assert infos["final_info"]["position_error"][:, 0].tolist() == [1.0, 12.0]
    assert infos["_final"].tolist() == [False, True] and "_final" not in infos["final_info"]
    assert list(infos) == ["position_error", "final_observation", "final_info", "_final"]  # the batch's key order


def test_a_sharded_task_gives_the_task_vector_envs_numbers_and_trains_through_the_sb3_adapter() -> None:
    kwargs = {"n_robots": 2, "filter": {"n_particles": 64}}
    actions = np.random.default_rng(5).uniform(-1, 1, (8, 3, 2, 2))
    expected = trajectory(short_loop_v0.vector_env(3, **kwargs), actions, seed=2)
    sharded = short_loop_v0.vector_env(3, workers=2, **kwargs)
    assert sharded.team is not None and sharded.action_mode == "guided" and sharded.max_cycles > 0
    assert_same(expected, trajectory(sharded, actions, seed=2))
    venv = BatchedVecEnv(short_loop_v0.vector_env(3, workers=2, **kwargs))
    assert venv.is_task and venv.num_envs == 6
    venv.seed(2)
    venv.reset()
    venv.step_async(np.zeros((6, 2)))
    observations, _rewards, dones, infos = venv.step_wait()
    assert observations.shape == (6, sharded.single_observation_space.shape[0]) and not dones.any()
    assert set(infos[0]) >= {"position_error", "collisions", "route_laps", "loop_time_s"}
    venv.close()


def test_gymnasiums_vector_adapter_runs_on_a_sharded_env() -> None:
    expected = SlotVectorEnv(coopnav_env.vector_env(2, **CONFIG))
    adapter = SlotVectorEnv(coopnav_env.vector_env(2, workers=2, **CONFIG))
    for env in (expected, adapter):
        env.reset(seed=1)
    actions = np.random.default_rng(0).uniform(-1, 1, (6, 2))
    want, got = expected.step(actions), adapter.step(actions)
    assert got[0].shape == (6, adapter.single_observation_space.shape[0])
    assert np.array_equal(want[0], got[0]) and np.array_equal(want[1], got[1])
    assert np.array_equal(want[4]["nees"], got[4]["nees"]) and got[4]["_nees"].all()
    expected.close()
    adapter.close()


def test_bad_actions_are_refused_in_the_callers_process_naming_the_global_env() -> None:
    env = coopnav_env.vector_env(3, workers=2, **CONFIG)
    env.reset(seed=0)
    actions = np.zeros((3, 3, 2))
    actions[2, 1, 0] = np.nan  # env 2 is env 0 of the second worker
    with pytest.raises(ValueError, match="env 2: action of robot_1 is not finite"):
        env.step(actions)
    with pytest.raises(ValueError, match=r"actions must have shape \(n_envs, n_agents, action size\) = \(3, 3, 2\)"):
        env.step(np.zeros((2, 3, 2)))
    with pytest.warns(UserWarning, match="clipped"):
        env.step(np.full((3, 3, 2), 2.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # warned once
        env.step(np.full((3, 3, 2), 2.0))
    env.close()
    env.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        env.reset(seed=0)


def test_a_workers_exception_is_raised_in_the_caller_with_its_message() -> None:
    env = coopnav_env.vector_env(2, workers=2, **CONFIG)
    with pytest.raises(ConfigError, match="fusion_roles"):  # the caller's own shard (0) raises it first
        env.reset(seed=0, options={"fusion_roles": "nonsense"})
    assert env.reset(seed=0)[0].shape[0] == 2  # the pipes are still in step
    env._local.only_here = 1  # a command that fails in the worker alone
    with pytest.raises(AttributeError, match="only_here") as raised:
        env.get_shard_attribute("only_here")
    assert isinstance(raised.value.__cause__, WorkerError) and "worker 1 (envs 1-1)" in str(raised.value.__cause__)
    assert env.get_shard_attribute("n_envs") == [1, 1]
    env.close()
    with pytest.raises(ConfigError, match="no_such_option"):
        coopnav_env.vector_env(2, workers=2, filter={"no_such_option": 1})
    with pytest.raises(ValueError, match="rendering needs workers=1"):
        coopnav_env.vector_env(2, workers=2, render_mode="rgb_array")
    with pytest.raises(RuntimeError, match="before reset"):
        ShardedVectorEnv(coopnav_env.VectorCoopNavEnv, 2, 2, **CONFIG).step(np.zeros((2, 3, 2)))


def test_a_worker_that_dies_is_reported_instead_of_hanging_the_caller() -> None:
    env = coopnav_env.vector_env(2, workers=2, **CONFIG)
    env.reset(seed=0)
    env._processes[1].kill()
    env._processes[1].join(timeout=10)
    with pytest.raises(WorkerError, match=r"worker 1 \(envs 1-1\) died \(exit code -9\)"):
        env.step(np.zeros((2, 3, 2)))
    with pytest.raises(RuntimeError, match="closed"):
        env.step(np.zeros((2, 3, 2)))
