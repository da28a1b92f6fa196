"""Frames (time, scale bar, legend, hook geometry, detections) and episode recording to mp4 / gif."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from PIL import Image

import coopnav_env
from coopnav_env.config import build_config
from coopnav_env.filter.measurements import Detections
from coopnav_env.sim.recording import record_episode
from coopnav_env.sim.rendering import LEGEND, Polyline, ReferencePaths, Renderer, render_fps, robot_colour, scale_bar_length_m

BACKGROUND = (250, 250, 250)
STOP = np.zeros(2, dtype=np.float32)


def still(observations: dict) -> dict:
    """A policy that stops every robot (so frames differ only by what the renderer adds)."""
    return {agent: STOP for agent in observations}


def forward(observations: dict) -> dict:
    return {agent: np.array([0.5, 0.2], dtype=np.float32) for agent in observations}


@pytest.fixture
def env(small_config):
    env = coopnav_env.parallel_env(render_mode="rgb_array", **small_config)
    yield env
    env.close()


def test_render_fps_follows_the_control_period() -> None:
    assert render_fps(build_config(dt_s=0.1)) == pytest.approx(10.0)
    assert render_fps(build_config(dt_s=0.05)) == pytest.approx(20.0)
    assert render_fps(build_config(dt_s=0.25)) == pytest.approx(4.0)


def test_scale_bar_is_a_round_length_near_a_fifth_of_the_arena() -> None:
    assert scale_bar_length_m(60.0) == 10.0
    assert scale_bar_length_m(12.0) == 2.0
    assert scale_bar_length_m(3.0) == 0.5
    assert scale_bar_length_m(0.2) == 0.1  # the smallest bar even when it exceeds a fifth


def test_frame_size_is_video_friendly_and_width_is_the_configured_one(env) -> None:
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape[1] == env.config.render_size_px
    assert frame.shape[0] % 16 == 0
    renderer = env._renderer
    assert frame.shape[0] > renderer.arena_height_px  # the strip sits below the arena, covering none of it


def test_strip_shows_the_time_it_changes_with_steps_only_there(env) -> None:
    env.reset(seed=0)
    first = env.render()
    env.step(still(env.observation_spaces))
    second = env.render()
    top = env._renderer.arena_height_px
    row = env._renderer.row_px
    time_box = (slice(top, top + row), slice(0, 80))
    assert not np.array_equal(first[time_box], second[time_box])  # "t = 0.0 s" -> "t = 0.1 s"
    legend_rows = slice(top + row, None)
    assert np.array_equal(first[legend_rows], second[legend_rows])  # legend and robot keys are fixed
    assert (np.any(first[legend_rows] != 255, axis=2)).sum() > 500  # and drawn


def test_legend_wraps_inside_narrow_frames(small_config) -> None:
    renderer = Renderer(build_config(render_size_px=200, **small_config), "rgb_array")
    rows = {row for row, _, _, _ in renderer.legend}
    assert len(rows) > 2
    assert [label for _, _, label, _ in renderer.legend] == [label for label, _ in LEGEND]
    for _, x, label, _ in renderer.legend:
        assert x + 30 + renderer.font.size(label)[0] <= 200 or x == 10  # an entry too wide starts its own row


def test_extra_render_hook_draws_reference_paths_and_env_still_pickles(env) -> None:
    env.reset(seed=0)
    without = env.render()
    path = np.array([[5.0, 5.0], [10.0, 5.0], [10.0, 8.0]])
    env.extra_render = ReferencePaths([path])
    with_path = env.render()
    changed = np.any(without != with_path, axis=2)
    assert changed.sum() > 50
    ys, xs = np.nonzero(changed)
    px = np.array([env._renderer.to_px(p) for p in path])
    assert xs.min() >= px[:, 0].min() - 3 and xs.max() <= px[:, 0].max() + 3  # only along the path
    assert tuple(with_path[ys[0], xs[0]]) == robot_colour(0)
    restored = pickle.loads(pickle.dumps(env))
    assert isinstance(restored.extra_render, ReferencePaths)


def test_any_polyline_style_from_a_custom_hook(env) -> None:
    env.reset(seed=0)
    base = env.render()
    line = np.array([[2.0, 2.0], [12.0, 2.0]])
    counts = {}
    for style in ("solid", "dashed", "dotted"):
        env.extra_render = lambda _env, style=style: [Polyline(line, (255, 0, 255), style, 1, "goal")]
        frame = env.render()
        counts[style] = int(np.all(frame == (255, 0, 255), axis=2).sum())
    assert counts["solid"] > counts["dashed"] > 0
    assert counts["dotted"] > 0
    assert int(np.all(base == (255, 0, 255), axis=2).sum()) == 0
    top = env._renderer.arena_height_px
    assert np.all(frame[top:] == (255, 0, 255), axis=2).any()  # the hook's "goal" label has a legend symbol
    assert not np.all(base[top:] == (255, 0, 255), axis=2).any()


def test_detections_are_drawn_along_the_measured_range_and_bearing(env) -> None:
    env.reset(seed=0)
    n = env.config.n_robots + 1
    none = Detections(np.zeros((n, n), dtype=bool), np.zeros((n, n)), np.zeros((n, n)))
    env.last_detections = none
    base = env.render()
    pose = env.world.robot_poses()[0]
    visible = np.zeros((n, n), dtype=bool)
    visible[1, 0] = True  # robot 0 sees the beacon
    ranges, bearings = np.zeros((n, n)), np.zeros((n, n))
    ranges[1, 0], bearings[1, 0] = 6.0, 0.5
    env.last_detections = Detections(visible, ranges, bearings)
    frame = env.render()
    angle = pose[2] + 0.5
    far_point = pose[:2] + 5.0 * np.array([np.cos(angle), np.sin(angle)])  # beyond the car, on the line
    x, y = env._renderer.to_px(far_point)
    window = (slice(y - 1, y + 2), slice(x - 1, x + 2))
    assert np.any(frame[window] != base[window])


def test_particles_are_drawn(env) -> None:
    env.reset(seed=0)
    base = env.render()
    env.localizer.filter.particles[0, :, :2] = [20.0, 10.0]  # move robot 0's cloud to one empty spot
    frame = env.render()
    x, y = env._renderer.to_px(np.array([20.0, 10.0]))
    assert np.any(frame[y, x] != base[y, x])


# -- recording ------------------------------------------------------------------


def gif_frames(path) -> tuple[int, tuple[int, int], int]:
    with Image.open(path) as image:
        return image.n_frames, image.size, image.info["duration"]


def mp4_frames(path) -> list[np.ndarray]:
    import imageio.v2 as imageio

    with imageio.get_reader(path) as reader:
        return list(reader.iter_data())


@pytest.mark.parametrize("form", ["parallel", "aec", "raw_aec"])
def test_record_episode_to_gif_for_each_env_form(form, small_config, tmp_path) -> None:
    make = {"parallel": coopnav_env.parallel_env, "aec": coopnav_env.env, "raw_aec": coopnav_env.raw_env}[form]
    env = make(render_mode="rgb_array", **small_config)
    count = record_episode(env, forward, tmp_path / "episode.gif", seed=1, max_steps=5)
    assert count == 6  # the reset frame and one per step
    n_frames, size, duration = gif_frames(tmp_path / "episode.gif")
    renderer = env.unwrapped._renderer
    assert n_frames == 6 and size == renderer.size
    assert duration == 100  # 10 frames/s at dt_s = 0.1
    env.close()


@pytest.mark.parametrize("form", ["parallel", "aec"])
def test_record_episode_to_mp4(form, small_config, tmp_path) -> None:
    make = {"parallel": coopnav_env.parallel_env, "aec": coopnav_env.env}[form]
    env = make(render_mode="rgb_array", **small_config)
    count = record_episode(env, forward, tmp_path / "nested" / "episode.mp4", seed=1, max_steps=7, fps=5)
    frames = mp4_frames(tmp_path / "nested" / "episode.mp4")
    assert count == 8 and len(frames) == 8
    width, height = env.unwrapped._renderer.size
    assert frames[0].shape == (height, width, 3)
    assert not np.array_equal(frames[0], frames[-1])  # the robots moved
    env.close()


def test_record_runs_to_the_episode_end_and_stops_when_the_policy_is_done(small_config, tmp_path) -> None:
    env = coopnav_env.parallel_env(render_mode="rgb_array", **{**small_config, "max_cycles": 4})
    assert record_episode(env, still, tmp_path / "all.gif") == 5

    class Done:
        done = False
        calls = 0

        def act(self, observations: dict) -> dict:
            self.calls += 1
            self.done = self.calls >= 2
            return still(observations)

    assert record_episode(env, still, tmp_path / "lapse.gif", every=2) == 3  # steps 0, 2, 4

    setups: list[int] = []
    count = record_episode(env, Done(), tmp_path / "done.gif", on_reset=lambda e, obs: setups.append(len(obs)))
    assert count == 3 and setups == [env.config.n_robots]
    env.close()


def test_record_rejects_bad_input(small_config, tmp_path) -> None:
    env = coopnav_env.parallel_env(render_mode="rgb_array", **small_config)
    with pytest.raises(ValueError, match="must end in one of"):
        record_episode(env, still, tmp_path / "episode.avi", max_steps=1)
    with pytest.raises(TypeError, match="policy must be"):
        record_episode(env, 3, tmp_path / "episode.gif", max_steps=1)
    with pytest.raises(ValueError, match="fps must be > 0"):
        record_episode(env, still, tmp_path / "episode.gif", max_steps=1, fps=0)
    with pytest.raises(ValueError, match="every must be >= 1"):
        record_episode(env, still, tmp_path / "episode.gif", max_steps=1, every=0)
    with pytest.raises(ValueError, match="max_steps"):
        record_episode(env, still, tmp_path / "episode.gif", max_steps=-1)
    with pytest.raises(ValueError, match="render_mode='rgb_array'"):
        record_episode(coopnav_env.parallel_env(**small_config), still, tmp_path / "episode.gif", max_steps=1)
    env.close()
