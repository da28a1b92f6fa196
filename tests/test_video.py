"""Video of every env form: task envs (parallel and AEC), Gymnasium's RecordVideo, SB3's VecVideoRecorder."""

from __future__ import annotations

from pathlib import Path

import gymnasium
import imageio.v3 as iio
import numpy as np
import pytest

import coopnav_env
from coopnav_env.tasks import tiny_loop_v0


def forward(observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {agent: np.array([0.5, 0.0], dtype=np.float32) for agent in observations}


def video_frames(path: Path) -> np.ndarray:
    return np.asarray(iio.imread(path))


@pytest.mark.parametrize("form", ["parallel", "aec"])
def test_task_envs_record_to_a_video(form: str, tmp_path: Path) -> None:
    make = tiny_loop_v0.parallel_env if form == "parallel" else tiny_loop_v0.env
    env = make(team="convoy", n_robots=2, action_mode="direct", render_mode="rgb_array")
    count = coopnav_env.record_episode(env, forward, tmp_path / "task.gif", seed=0, max_steps=4)
    frames = video_frames(tmp_path / "task.gif")
    assert count == 5 == len(frames)
    assert frames.shape[-1] == 3 and frames.shape[1] % 16 == 0


def test_gymnasium_record_video_on_the_single_agent_task(tmp_path: Path) -> None:
    env = coopnav_env.SingleAgentTaskEnv(scenario="tiny_loop", team="convoy", n_robots=2, render_mode="rgb_array")
    assert env.metadata["render_fps"] == pytest.approx(1 / env.task.env.config.dt_s)
    recorder = gymnasium.wrappers.RecordVideo(env, str(tmp_path), episode_trigger=lambda episode: True, disable_logger=True)
    recorder.reset(seed=0)
    for _ in range(6):
        recorder.step(recorder.action_space.sample())
    recorder.close()
    videos = sorted(tmp_path.glob("*.mp4"))
    assert len(videos) == 1
    frames = video_frames(videos[0])
    assert len(frames) == 7  # the reset frame and one per step
    assert frames.shape[-1] == 3


def test_sb3_vec_video_recorder_on_the_vec_env_adapter(tmp_path: Path) -> None:
    from stable_baselines3.common.vec_env import VecVideoRecorder

    from training.vec_env import MultiAgentVecEnv

    kwargs = {"scenario": "tiny_loop", "team": "convoy", "n_robots": 2, "action_mode": "direct", "render_mode": "rgb_array"}
    venv = MultiAgentVecEnv(kwargs, n_copies=2)
    assert venv.render_mode == "rgb_array"
    venv.reset()
    images = venv.get_images()
    assert len(images) == venv.num_envs == 4 and images[0] is images[1]  # agents of one copy share its frame
    recorder = VecVideoRecorder(venv, str(tmp_path), record_video_trigger=lambda step: step == 0, video_length=5)
    recorder.reset()
    for _ in range(5):
        recorder.step(np.zeros((venv.num_envs, 2), dtype=np.float32))
    single = venv.get_images()[0]
    assert single is not None
    recorder.close()
    videos = sorted(tmp_path.glob("*.mp4"))
    assert len(videos) == 1
    frames = video_frames(videos[0])
    assert len(frames) >= 5 and frames.shape[1:3] == (2 * single.shape[0], single.shape[1])  # two copies tiled


def test_vector_env_renders_its_chosen_env_to_a_video(tmp_path: Path) -> None:
    from coopnav_env.sim.recording import write_video

    vector = coopnav_env.vector_env(3, render_mode="rgb_array", render_env=1, n_robots=2, max_cycles=4)
    single = coopnav_env.parallel_env(render_mode="rgb_array", n_robots=2, max_cycles=4)
    vector.reset(seed=0)
    single.reset(seed=coopnav_env.env_seed(0, 1))
    assert np.array_equal(vector.render(), single.render())  # env 1 of the batch is that single env

    def frames():
        yield vector.render()
        for _ in range(6):  # across the autoreset at step 4: the trails restart with the new episode
            vector.step(np.full((3, 2, 2), 0.5, dtype=np.float32))
            yield vector.render()

    assert write_video(frames(), tmp_path / "vector.gif", fps=10) == 7
    assert len(video_frames(tmp_path / "vector.gif")) == 7
    with pytest.raises(ValueError, match="render_env"):
        coopnav_env.vector_env(2, render_mode="rgb_array", render_env=2)


def test_sb3_vec_video_recorder_on_the_batched_adapter(tmp_path: Path) -> None:
    from stable_baselines3.common.vec_env import VecVideoRecorder

    from training.batched_vec_env import BatchedVecEnv

    venv = BatchedVecEnv(coopnav_env.vector_env(2, render_mode="rgb_array", render_env=1, n_robots=2))
    assert venv.render_mode == "rgb_array"
    recorder = VecVideoRecorder(venv, str(tmp_path), record_video_trigger=lambda step: step == 0, video_length=4)
    recorder.reset()
    images = venv.get_images()
    assert images[0] is None and images[2] is not None and images[2] is images[3]  # env 1's slots
    for _ in range(4):
        recorder.step(np.zeros((venv.num_envs, 2), dtype=np.float32))
    recorder.close()
    videos = sorted(tmp_path.glob("*.mp4"))
    assert len(videos) == 1 and len(video_frames(videos[0])) >= 4
