"""The compiled path lookups agree with the numpy Path reference; PathFollower and ProgressTracker run them."""

from __future__ import annotations

import numpy as np
import pytest

from coopnav_env.nav import nav_kernels
from coopnav_env.nav.paths import Path, catmull_rom_closed, circle
from coopnav_env.nav.progress import ProgressTracker

LOOP = catmull_rom_closed([(23, 18), (29, 13), (36, 15), (37, 23), (30, 27), (24, 23)])
LINE = Path(np.stack([np.linspace(0, 10, 201), np.zeros(201)], axis=1), closed=False)


@pytest.mark.parametrize("path", [LOOP, LINE, circle((6, 6), 3.0)], ids=["loop", "open_line", "circle"])
def test_kernel_lookups_match_the_numpy_path(path: Path) -> None:
    args = nav_kernels.packed_path(path)
    rng = np.random.default_rng(0)
    for s in rng.uniform(-5, path.length + 5, 50):
        np.testing.assert_allclose(nav_kernels.point(*args, float(s)), path.point(s), atol=1e-12)
        assert nav_kernels.heading(args[1], args[3], args[4], args[5], args[6], float(s)) == pytest.approx(float(path.heading(s)))
    lo, hi = path.points.min(axis=0) - 1, path.points.max(axis=0) + 1
    for xy in rng.uniform(lo, hi, (50, 2)):
        full = nav_kernels.nearest(*args, float(xy[0]), float(xy[1]), 0.0, 0.0, False)
        assert full == pytest.approx(path.nearest(xy), abs=1e-9)
        hint = float(rng.uniform(0, path.length))
        windowed = nav_kernels.nearest(*args, float(xy[0]), float(xy[1]), hint, 3.0, True)
        assert windowed == pytest.approx(path.nearest(xy, hint, 3.0), abs=1e-9)


def test_tracker_clips_steps_and_credits_only_inside_the_corridor() -> None:
    tracker = ProgressTracker(LINE, window_m=3.0, max_step_m=0.5, corridor_m=1.0)
    tracker.reset(np.array([1.0, 0.0]))
    assert tracker.step(np.array([2.0, 0.2])) == pytest.approx(0.5)  # a 1 m jump is clipped to max_step_m
    assert tracker.step(np.array([2.5, 3.0])) == 0.0  # 3 m off the path: outside the corridor
    assert tracker.s_m == pytest.approx(2.5)  # the projection still moves on
    assert tracker.total_m == pytest.approx(0.5)


def test_packed_paths_pad_paths_of_different_lengths() -> None:
    packed = nav_kernels.PackedPaths.pack([LOOP, LINE])
    assert packed.points.shape[0] == 2 and packed.n_seg.tolist() == [len(LOOP._seg), len(LINE._seg)]
    assert packed.closed.tolist() == [True, False]
    with pytest.raises(ValueError, match="at least one path"):
        nav_kernels.PackedPaths.pack([])

