"""training.plot_episode: one episode's figure and metrics, the arena's numbers for the same seed."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("stable_baselines3")

from training.arena import episode_metrics, task_for
from training.plot_episode import main
from training.policies import make_controller


def test_plot_episode_prints_the_arena_metrics_of_that_seed(tmp_path, capsys) -> None:
    out = tmp_path / "episode.png"
    main(["--scenario", "tiny_loop", "--policy", "route_follower@convoy:2", "--compare", "route_follower", "--seed", "3",
          "--out", str(out)])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    controller = make_controller("route_follower@convoy:2")
    task = task_for(controller, "tiny_loop")
    assert task is not None
    expected = episode_metrics(task, controller, 3)
    assert summary["mean_error_m"] == pytest.approx(expected["mean_error_m"], abs=1e-4)
    assert summary["return"] == pytest.approx(expected["return"], abs=1e-4)
    assert summary["compare"]["policy"] == "route_follower" and out.stat().st_size > 10_000


def test_plot_episode_refuses_a_model_of_another_scenario(tmp_path) -> None:
    with pytest.raises(ValueError, match="does not play on"):
        main(["--scenario", "short_loop", "--policy", "scripted:propagator", "--out", str(tmp_path / "x.png")])
