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
