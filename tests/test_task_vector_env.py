"""The task vector env: env k equals the single task env with seed env_seed(s, k), bit for bit, for any thread count."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from coopnav_env.backend import NUMBA_AVAILABLE
from coopnav_env.filter import kernels
from coopnav_env.sim.vector_env import env_seed
from coopnav_env.tasks.registry import TASKS

KEYS = ("obs", "reward", "terminated", "truncated", "position_error", "route_laps")


def run_vector(module, n_envs: int, seed: int, actions: np.ndarray, **kwargs) -> dict[str, list]:
    env = module.vector_env(n_envs, **kwargs)
    obs, infos = env.reset(seed=seed)
    out: dict[str, list] = {key: [] for key in KEYS} | {"final": [], "first": obs}
    for step_actions in actions:
        obs, reward, terminated, truncated, infos = env.step(step_actions)
        assert obs.dtype == np.float32 and obs.shape == (n_envs, env.n_agents, env.single_observation_space.shape[0])
        final = infos["_final"]
        # The last step of an ended episode is the final observation; its infos the final info.
        last = np.where(final[:, None, None], infos["final_observation"], obs) if final.any() else obs
        step_infos = infos["final_info"] if final.any() else infos
        out["obs"].append(last)
        out["reward"].append(reward)
        out["terminated"].append(terminated)
        out["truncated"].append(truncated)
        out["position_error"].append(np.where(final[:, None], step_infos["position_error"], infos["position_error"]))
        out["route_laps"].append(np.where(final[:, None], step_infos["route_laps"], infos["route_laps"]))
        out["final"].append((final.copy(), obs))
    return out


def run_single(module, seed: int, actions: np.ndarray, **kwargs) -> dict[str, list]:
    env = module.parallel_env(**kwargs)
    obs, _ = env.reset(seed=seed)
    agents = env.possible_agents

    def stack(d, key=None):
        return np.stack([d[a] if key is None else d[a][key] for a in agents])

    out: dict[str, list] = {key: [] for key in KEYS} | {"restarts": [], "first": stack(obs)}
    for t, step_actions in enumerate(actions):
        obs, reward, terminated, truncated, infos = env.step({a: step_actions[i] for i, a in enumerate(agents)})
        out["obs"].append(stack(obs))
        out["reward"].append(stack(reward))
        out["terminated"].append(stack(terminated))
        out["truncated"].append(stack(truncated))
        out["position_error"].append(stack(infos, "position_error"))
        out["route_laps"].append(stack(infos, "route_laps"))
        if not env.agents:  # the vector env's same-step autoreset, by hand (the seed continues the env's stream)
            obs, _ = env.reset()
            out["restarts"].append((t, stack(obs)))
    return out


def compare(module, n_envs: int, seed: int, actions: np.ndarray, **kwargs) -> int:
    """Assert env k of the batch equals the single task env; returns how many episodes ended."""
    batch = run_vector(module, n_envs, seed, actions, **kwargs)
    ended = 0
    for k in range(n_envs):
        single = run_single(module, env_seed(seed, k), actions[:, k], **kwargs)
        np.testing.assert_array_equal(batch["first"][k], single["first"])
        for key in KEYS:
            for t, (b, s) in enumerate(zip(batch[key], single[key], strict=True)):
                np.testing.assert_array_equal(b[k], s, err_msg=f"{key}, env {k}, step {t}")
        restarts = [t for t, (final, _) in enumerate(batch["final"]) if final[k]]
        assert restarts == [t for t, _ in single["restarts"]]
        for t, first in single["restarts"]:
            np.testing.assert_array_equal(batch["final"][t][1][k], first, err_msg=f"restart of env {k} at step {t}")
        ended += len(restarts)
    return ended


@pytest.mark.parametrize("name", TASKS)
def test_env_k_of_every_task_equals_the_single_task_env_with_its_seed(name: str) -> None:
    module = importlib.import_module(f"coopnav_env.tasks.{name}_v0")
    n_envs, seed = 2, 13
    actions = np.random.default_rng(4).uniform(-1, 1, (70, n_envs, 2, 2))
    ended = compare(module, n_envs, seed, actions, n_robots=2, max_cycles=30, filter={"n_particles": 64})
    assert ended == 2 * n_envs  # truncated at 30 and 60: two autoresets per env


def test_terminations_holds_and_the_direct_mode_match_too() -> None:
    module = importlib.import_module("coopnav_env.tasks.tiny_loop_v0")
    rng = np.random.default_rng(9)
    # guided_hold: a few short holds; at full speed tiny_loop's loop closes in ~19 s, so episodes terminate.
    steps = 330
    actions = np.ones((steps, 3, 2, 3))
    actions[..., 1] = rng.uniform(-0.3, 0.3, (steps, 3, 2))
    actions[..., 2] = np.where(rng.random((steps, 3, 2)) < 0.01, 1.0, -1.0)
    batch = run_vector(module, 3, 2, actions, n_robots=2, action_mode="guided_hold")
    assert any(t.any() for t in batch["terminated"])  # some env closed every loop: terminated, then reset
    hold = module.parallel_env(n_robots=2, action_mode="guided_hold").observation_layout.slices["hold"]
    assert any(o[..., hold].any() for o in batch["obs"])  # someone held (the hold part of the observation)
    compare(module, 3, 2, actions, n_robots=2, action_mode="guided_hold")
    direct = rng.uniform(-1, 1, (40, 2, 2, 2))
    compare(module, 2, 8, direct, n_robots=2, action_mode="direct", max_cycles=25)


def test_bad_actions_and_shapes_are_named() -> None:
    module = importlib.import_module("coopnav_env.tasks.tiny_loop_v0")
    env = module.vector_env(2, n_robots=2)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros((2, 2, 2)))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(n_envs, n_agents, action size\)"):
        env.step(np.zeros((2, 2, 3)))
    bad = np.zeros((2, 2, 2))
    bad[1, 0, 1] = np.nan
    with pytest.raises(ValueError, match="env 1: action of robot_0 is not finite"):
        env.step(bad)
    with pytest.raises(ValueError, match="n_envs"):
        module.vector_env(0)


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="thread counts are numba's")
def test_task_vector_results_do_not_depend_on_the_numba_thread_count() -> None:
    import numba

    module = importlib.import_module("coopnav_env.tasks.short_loop_v0")
    n_envs = 24  # 24 x 3 robots x 256 particles and 64 rays: the threaded ray cast and filter kernels run
    assert n_envs * 3 * 256 >= kernels.PARALLEL_MIN_PARTICLES
    actions = np.random.default_rng(1).uniform(-1, 1, (30, n_envs, 3, 2))
    before = numba.get_num_threads()
    results = {}
    try:
        for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(threads)
            results[threads] = run_vector(module, n_envs, 5, actions, n_robots=3, max_cycles=20,
                                          sensors={"n_rays": 64}, filter={"n_particles": 256})
    finally:
        numba.set_num_threads(before)
    one, two = results[1], results[max(results)]
    for key in KEYS:
        for a, b in zip(one[key], two[key], strict=True):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(("name", "team"), [("far_loop", "propagator"), ("short_loop", "opposite_directions")])
def test_teams_with_several_paths_and_fusion_roles_match(name: str, team: str) -> None:
    module = importlib.import_module(f"coopnav_env.tasks.{name}_v0")
    n = 3 if team == "propagator" else 2
    actions = np.random.default_rng(6).uniform(-1, 1, (45, 2, n, 2))
    assert compare(module, 2, 4, actions, team=team, max_cycles=20, filter={"n_particles": 64}) == 4
