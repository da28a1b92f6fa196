"""The vector env: env k of a batch equals a single env with its seed, bit for bit, for any thread count."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest

import coopnav_env
from coopnav_env.backend import NUMBA_AVAILABLE
from coopnav_env.filter import kernels
from coopnav_env.sim.gym_vector import SlotVectorEnv
from coopnav_env.sim.observation import build_observations
from coopnav_env.sim.vector_env import env_seed

# Short episodes so the run crosses several autoresets; injection exercises the filter's extra draws (the likelihood
# trigger: it injects in most steps, the innovation test seldom).
CONFIG = {
    "n_robots": 3, "max_cycles": 45, "filter": {"n_particles": 96, "injection": True, "injection_trigger": "likelihood"},
    "sensors": {"n_rays": 16},
}  # fmt: skip
STEPS = 150


def run_vector(n_envs: int, seed: int, actions: np.ndarray, **config) -> dict[str, list[np.ndarray]]:
    env = coopnav_env.vector_env(n_envs, **config)
    obs, infos = env.reset(seed=seed)
    out: dict[str, list[np.ndarray]] = {"obs": [obs], "reward": [], "truncated": [], "true_pose": [infos["true_pose"]],
                                        "nees": [infos["nees"]], "final": []}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the actions go beyond [-1, 1] on purpose (clipping)
        for t in range(len(actions)):
            obs, reward, terminated, truncated, infos = env.step(actions[t])
            assert obs.dtype == np.float32 and obs.shape == (n_envs, env.n_agents, env.observation_layout.size)
            assert not terminated.any()
            out["obs"].append(obs)
            out["reward"].append(reward)
            out["truncated"].append(truncated)
            out["true_pose"].append(infos["true_pose"])
            out["nees"].append(infos["nees"])
            out["final"].append(infos["final_observation"] if infos["_final"].any() else None)
    return out


def run_single(seed: int, actions: np.ndarray, **config) -> dict[str, list[np.ndarray]]:
    env = coopnav_env.parallel_env(**config)
    obs, infos = env.reset(seed=seed)
    agents = env.possible_agents

    def stack(d, key=None):
        return np.stack([d[a] if key is None else d[a][key] for a in agents])

    out = {"obs": [stack(obs)], "reward": [], "truncated": [], "true_pose": [stack(infos, "true_pose")],
           "nees": [np.array([infos[a]["nees"] for a in agents])], "final": []}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for t in range(len(actions)):
            obs, reward, _, truncated, infos = env.step({a: actions[t, i] for i, a in enumerate(agents)})
            final = None
            if not env.agents:  # the vector env's same-step autoreset, by hand
                final = stack(obs)
                obs, infos = env.reset()
            out["obs"].append(stack(obs))
            out["reward"].append(np.array([reward[a] for a in agents]))
            out["truncated"].append(np.array([truncated[a] for a in agents]))
            out["true_pose"].append(stack(infos, "true_pose"))
            out["nees"].append(np.array([infos[a]["nees"] for a in agents]))
            out["final"].append(final)
    return out


def random_actions(n_envs: int, steps: int, seed: int = 3) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.2, 1.2, (steps, n_envs, CONFIG["n_robots"], 2))


# Each particle's steering offset: one more per-particle state gathered, roughened and folded into the draws.
STEERING_OFFSET_CONFIG = {**CONFIG, "filter": {**CONFIG["filter"], "steering_offset_std_rad": 0.002}}


@pytest.mark.parametrize("config", [CONFIG, STEERING_OFFSET_CONFIG], ids=["default", "steering-offset"])
def test_env_k_of_a_batch_equals_a_single_env_with_its_seed_bitwise(config: dict) -> None:
    n_envs, seed = 4, 21
    actions = random_actions(n_envs, STEPS)
    batch = run_vector(n_envs, seed, actions, **config)
    assert sum(f is not None for f in batch["final"]) == STEPS // CONFIG["max_cycles"]  # autoresets happened
    for k in range(n_envs):
        single = run_single(env_seed(seed, k), actions[:, k], **config)
        for key in ("obs", "reward", "truncated", "true_pose", "nees"):
            for t, (b, s) in enumerate(zip(batch[key], single[key], strict=True)):
                np.testing.assert_array_equal(b[k], s, err_msg=f"{key}, env {k}, step {t}")
        for b, s in zip(batch["final"], single["final"], strict=True):
            assert (b is None) == (s is None)
            if b is not None:
                np.testing.assert_array_equal(b[k], s)
    # The envs differ from each other (each has its own stream).
    assert not np.array_equal(batch["true_pose"][-1][0], batch["true_pose"][-1][1])


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="thread counts are numba's")
def test_results_do_not_depend_on_the_numba_thread_count() -> None:
    import numba

    # 24 envs x 3 robots x 64 rays = 4608 rays and 72 filters x 256 particles: above PARALLEL_MIN_RAYS
    # and PARALLEL_MIN_PARTICLES, so the threaded ray cast, predict and estimate kernels run.
    config = {**CONFIG, "sensors": {"n_rays": 64}, "filter": {"n_particles": 256}}
    n_envs = 24
    assert n_envs * 3 * 256 >= kernels.PARALLEL_MIN_PARTICLES
    actions = random_actions(n_envs, 40)
    before = numba.get_num_threads()
    results = {}
    try:
        for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(threads)
            results[threads] = run_vector(n_envs, 5, actions, **config)
    finally:
        numba.set_num_threads(before)
    one, two = results[1], results[max(results)]
    for key in ("obs", "reward", "true_pose"):
        for a, b in zip(one[key], two[key], strict=True):
            np.testing.assert_array_equal(a, b)


def test_reset_without_seed_continues_each_env_stream_and_seeds_differ() -> None:
    env = coopnav_env.vector_env(2, **CONFIG)
    first, _ = env.reset(seed=1)
    again, _ = coopnav_env.vector_env(2, **CONFIG).reset(seed=1)
    np.testing.assert_array_equal(first, again)
    second, _ = env.reset()
    assert not np.array_equal(first, second)
    assert env_seed(1, 0) != env_seed(1, 1) != env_seed(2, 1)
    with pytest.raises(ValueError, match="seed"):
        env_seed(-1, 0)


def test_bad_actions_and_arguments_raise_precise_errors() -> None:
    env = coopnav_env.vector_env(2, **CONFIG)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((2, 3, 2)))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"\(n_envs, n_agents, action size\) = \(2, 3, 2\)"):
        env.step(np.zeros((2, 2)))
    bad = np.zeros((2, 3, 2))
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="env 1: action of robot_2 is not finite"):
        env.step(bad)
    with pytest.warns(UserWarning, match="clipped"):
        env.step(np.full((2, 3, 2), 3.0))
    with pytest.raises(ValueError, match="n_envs"):
        coopnav_env.vector_env(0)
    with pytest.raises(ValueError, match="renders 'rgb_array' only"):
        coopnav_env.vector_env(2, render_mode="human")


def test_spaces_and_attributes() -> None:
    env = coopnav_env.vector_env(3, **CONFIG)
    obs, infos = env.reset(seed=0)
    assert (env.n_envs, env.n_agents) == (3, 3)
    assert env.single_action_space.shape == (2,)
    assert env.observation_space.shape == (3, 3, env.single_observation_space.shape[0])
    assert env.action_space.shape == (3, 3, 2)
    assert env.observation_space.contains(obs)
    assert set(coopnav_env.INFO_KEYS) <= set(infos)
    assert infos["sees_teammates"].shape == (3, 3, 3) and not infos["sees_teammates"][:, [0, 1, 2], [0, 1, 2]].any()


def test_numba_observations_have_the_numpy_builders_bits() -> None:
    env = coopnav_env.vector_env(3, **{**CONFIG, "n_robots": 4})
    env.reset(seed=2)
    for _ in range(20):
        obs, *_ = env.step(np.random.default_rng(0).uniform(-1, 1, (3, 4, 2)))
    e = env.engine
    numpy_config = coopnav_env.build_config(e.config, backend="numpy")
    reference = build_observations(numpy_config, e.layout, e.scan, e.detections, e.estimates, e.covariances,
                                   e.ess / e.config.filter.n_particles, e.last_actions)
    np.testing.assert_array_equal(obs, reference)
    assert e.detections.visible[:, 1:, 1:].any()  # teammate columns are exercised


def test_gymnasium_slot_adapter_follows_same_step_autoreset() -> None:
    env = SlotVectorEnv(coopnav_env.vector_env(2, **{**CONFIG, "max_cycles": 5}))
    assert isinstance(env, gymnasium.vector.VectorEnv) and env.num_envs == 6
    assert env.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    obs, infos = env.reset(seed=4)
    assert obs.shape == (6, env.single_observation_space.shape[0]) and infos["position_error"].shape == (6,)
    for _ in range(5):
        obs, reward, terminated, truncated, infos = env.step(np.zeros((6, 2)))
    assert truncated.all() and not terminated.any() and reward.shape == (6,)
    assert infos["_final_obs"].all() and not np.array_equal(infos["final_obs"], obs)
    assert infos["final_info"]["position_error"].shape == (6,)


def test_sb3_adapter_has_the_multi_agent_vec_env_conventions() -> None:
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env  # noqa: F401 (SB3 importable)

    from training.batched_vec_env import BatchedVecEnv

    venv = BatchedVecEnv(coopnav_env.vector_env(2, **{**CONFIG, "max_cycles": 4}))
    assert venv.num_envs == 6
    venv.seed(9)
    obs = venv.reset()
    again = BatchedVecEnv(coopnav_env.vector_env(2, **{**CONFIG, "max_cycles": 4}))
    again.seed(9)
    np.testing.assert_array_equal(obs, again.reset())
    for t in range(4):
        venv.step_async(np.zeros((6, 2)))
        obs, rewards, dones, infos = venv.step_wait()
        assert dones.all() == (t == 3)
    assert rewards.dtype == np.float32 and np.all(rewards[:3] == rewards[0])  # the team's mean reward
    assert all(info["TimeLimit.truncated"] for info in infos)
    assert not np.array_equal(infos[0]["terminal_observation"], obs[0])  # the last observation, not the reset one
    assert "position_error" in infos[0]
