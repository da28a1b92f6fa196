"""Record an episode of any policy to a video file (mp4 or gif).

``record_episode(env, policy, "out/episode.mp4")`` resets the env, runs the
policy and writes one frame after the reset and one after every step. The env
is a PettingZoo parallel env built with ``render_mode="rgb_array"`` (an AEC env
is run through PettingZoo's ``aec_to_parallel``, which hands back the parallel
env it wraps). mp4 goes through imageio with imageio-ffmpeg (the ``video``
extra; its wheel ships the ffmpeg binary) and is streamed frame by frame; gif
goes through Pillow and keeps the episode in memory as palette images (one
byte per pixel), so keep gifs short.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

Policy = Callable[[dict[str, Any]], dict[str, Any]]
OnReset = Callable[[Any, dict[str, Any]], None]
"""Setup after the reset: ``on_reset(env, observations)``, e.g. a scripted policy's ``configure`` and ``reset``."""
VIDEO_SUFFIXES = (".mp4", ".gif")


def as_parallel(env: Any) -> Any:
    """The parallel form of ``env``: an AEC env through ``aec_to_parallel`` (which unwraps ``coopnav_env.env()``), else itself."""
    from pettingzoo import AECEnv
    from pettingzoo.utils.conversions import aec_to_parallel

    return aec_to_parallel(env) if isinstance(env, AECEnv) else env


def policy_function(policy: Any) -> Policy:
    """``observations -> actions`` of a callable or of an object with ``act(observations)``."""
    if hasattr(policy, "act") and callable(policy.act):
        return policy.act  # type: ignore[no-any-return]
    if callable(policy):
        return policy  # type: ignore[no-any-return]
    raise TypeError(f"policy must be a callable observations -> actions or have act(observations), got {type(policy).__name__}")


def episode_frames(
    env: Any,
    policy: Any,
    *,
    seed: int | None = None,
    max_steps: int | None = None,
    on_reset: OnReset | None = None,
    every: int = 1,
) -> Iterator[np.ndarray]:
    """Frames ``(H, W, 3)`` uint8 of one episode: after the reset, then after every ``every``-th step.

    Args:
        env: parallel (or AEC) env with ``render_mode="rgb_array"``.
        policy: callable ``observations -> actions`` (dicts keyed by agent) or an object with ``act``.
        seed: reset seed.
        max_steps: stop after this many steps (``None``: when the env ends the episode).
        on_reset: called as ``on_reset(parallel_env, observations)`` after the reset, before the first action.
        every: keep one frame in this many steps (a time-lapse; the env still renders only the kept frames).
    """
    env = as_parallel(env)
    mode = getattr(env, "render_mode", None)
    if mode != "rgb_array":
        raise ValueError(f"record_episode needs an env built with render_mode='rgb_array', got {mode!r}")
    if max_steps is not None and max_steps < 0:
        raise ValueError(f"max_steps must be >= 0 or None, got {max_steps}")
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    act = policy_function(policy)
    observations, _ = env.reset(seed=seed)
    if on_reset is not None:
        on_reset(env, observations)
    yield _frame(env)
    steps = 0
    while env.agents and (max_steps is None or steps < max_steps) and not getattr(policy, "done", False):
        observations, *_ = env.step(act(observations))
        steps += 1
        if steps % every == 0:
            yield _frame(env)


def _frame(env: Any) -> np.ndarray:
    frame = env.render()
    if not isinstance(frame, np.ndarray) or frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"env.render() must return an (H, W, 3) array, got {type(frame).__name__}")
    return frame


def write_video(frames: Iterator[np.ndarray], path: str | Path, fps: float) -> int:
    """Write frames to ``path`` (``.mp4`` or ``.gif`` by suffix) at ``fps`` [1/s]; return how many were written."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"video path must end in one of {VIDEO_SUFFIXES}, got {path.name!r}")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    path.parent.mkdir(parents=True, exist_ok=True)
    return _write_mp4(frames, path, fps) if suffix == ".mp4" else _write_gif(frames, path, fps)


def _write_mp4(frames: Iterator[np.ndarray], path: Path, fps: float) -> int:
    try:
        import imageio.v2 as imageio
    except ImportError as error:  # pragma: no cover - depends on the install
        raise ImportError("mp4 needs imageio and imageio-ffmpeg: pip install 'coopnav_env[video]'") from error
    count = 0
    # macro_block_size=1: the renderer already pads frames to 16 px blocks, so ffmpeg must not rescale
    with imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=1, pixelformat="yuv420p") as writer:
        for frame in frames:
            writer.append_data(_even(frame))  # type: ignore[attr-defined]
            count += 1
    return count


def _write_gif(frames: Iterator[np.ndarray], path: Path, fps: float) -> int:
    from PIL import Image

    images = [Image.fromarray(frame).quantize(colors=255) for frame in frames]
    if not images:
        raise ValueError("no frames to write")
    # GIF delays count in 10 ms, so durations are rounded to that
    images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000.0 / fps), loop=0, optimize=False)
    return len(images)


def _even(frame: np.ndarray) -> np.ndarray:
    """Pad to even width and height with the last row/column (yuv420p halves both)."""
    pad = ((0, frame.shape[0] % 2), (0, frame.shape[1] % 2), (0, 0))
    return np.pad(frame, pad, mode="edge") if any(p for p, _ in pad[:2]) else frame


def record_episode(
    env: Any,
    policy: Any,
    path: str | Path,
    *,
    seed: int | None = None,
    max_steps: int | None = None,
    fps: float | None = None,
    on_reset: OnReset | None = None,
    every: int = 1,
) -> int:
    """Run one episode of ``policy`` on ``env`` and write it to ``path``; return the number of frames.

    Args:
        env: PettingZoo parallel or AEC env built with ``render_mode="rgb_array"``.
        policy: callable ``observations -> actions`` or an object with ``act(observations)``; the episode also
            ends when the policy's ``done`` attribute (if any) turns true, as the scripted baselines' does.
        path: ``.mp4`` or ``.gif`` file; parent folders are created.
        seed: reset seed (``None``: the env's own).
        max_steps: at most this many steps; the file has ``steps // every + 1`` frames (``None``: to the episode's end).
        fps: frames per second [1/s]; ``None`` takes ``env.metadata["render_fps"]`` (real time).
        on_reset: called as ``on_reset(env, observations)`` after the reset, before the first action; a scripted
            baseline is set up with ``lambda env, obs: (policy.configure(env), policy.reset(obs))``.
        every: keep one frame in this many steps; at the default fps the video then plays ``every`` times faster.
    """
    if fps is None:
        fps = float(as_parallel(env).metadata["render_fps"])
    return write_video(episode_frames(env, policy, seed=seed, max_steps=max_steps, on_reset=on_reset, every=every), path, fps)
