"""Every committed model (``models/*/model.zip``) loads, fits the task its ``model.json`` names and acts.

Its arena seeds are held out from training and selection.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from training.arena import check_held_out, task_for
from training.policies import make_controller

MODELS = sorted(Path(__file__).resolve().parents[1].glob("models/*/model.zip"))
ARENA_SEEDS = list(range(100000, 100020))


def test_the_committed_models_are_there() -> None:
    names = {path.parent.name for path in MODELS}
    assert {"short_loop_wait20", "big_loop_kickstart2", "far_loop_kickstart3"} <= names


@pytest.mark.parametrize("path", MODELS, ids=lambda p: p.parent.name)
def test_a_committed_model_plays_its_task_on_held_out_seeds(path: Path) -> None:
    meta = json.loads((path.parent / "model.json").read_text())
    assert path.stat().st_size < 1_000_000
    controller = make_controller(str(path))
    task = task_for(controller, meta["scenario"])
    assert task is not None and len(task.possible_agents) == meta["n_robots"]
    check_held_out(controller, ARENA_SEEDS)  # the leaderboards' seeds are held out
    if meta.get("validation_seeds"):
        with pytest.raises(ValueError, match="validation_seeds"):
            check_held_out(controller, meta["validation_seeds"][:1])
    observations, _ = task.reset(seed=ARENA_SEEDS[0])
    controller.reset(task, ARENA_SEEDS[0], observations)
    for _ in range(3):
        actions = controller.act(task, observations)
        for agent in task.agents:
            assert task.action_space(agent).contains(np.asarray(actions[agent], dtype=np.float32)), (agent, actions[agent])
        observations, *_ = task.step(actions)


@pytest.mark.slow
def test_the_relay_team_closes_its_loops_more_accurately_than_master_slaves() -> None:
    # docs/training.md round 12: paired over the 20 held-out seeds; here two of them, each on its own.
    from training.arena import episode_metrics

    relay_team = make_controller(str(MODELS[0].parents[1] / "short_loop_relay3" / "model.zip"))
    strategy = make_controller("scripted:master_slaves_3")
    relay_task, strategy_task = task_for(relay_team, "short_loop"), task_for(strategy, "short_loop")
    assert relay_task is not None and strategy_task is not None
    for seed in ARENA_SEEDS[:2]:
        learned, scripted = episode_metrics(relay_task, relay_team, seed), episode_metrics(strategy_task, strategy, seed)
        assert learned["route_completion"] == 1.0 and learned["mean_error_m"] < scripted["mean_error_m"]
        assert learned["return"] > scripted["return"] + 30
