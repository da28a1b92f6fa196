"""The arena: checkpoints and their run's model.json, any SB3 algorithm, VecNormalize, held-out seeds,
one sample per team episode, paired comparisons, and the committed model."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from coopnav_env import stats
from training import arena, train
from training.central_critic import actor_observation
from training.leaderboard import Entry, load_entries, write_leaderboard
from training.policies import SB3Controller, find_metadata, make_controller

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "models" / "short_loop_convoy3" / "model.zip"


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny run as ``coopnav train`` writes it: 256 agent-steps, 2 robots, hold mode, central critic, VecNormalize,
    filters that update only while moving."""
    out = tmp_path_factory.mktemp("run") / "tiny"
    train.main(["--scenario", "tiny_loop", "--n-robots", "2", "--action-mode", "guided_hold", "--critic", "central",
                "--normalize", "--update-only-when-moving",
                "--timesteps", "256", "--n-envs", "1", "--n-steps", "64", "--checkpoint-every", "128",
                "--out", str(out), "--no-progress-bar"])
    return out


def test_checkpoint_reads_its_run_model_json_and_vecnormalize(run: Path) -> None:
    checkpoint = run / "checkpoints" / "ppo_128_steps.zip"
    assert find_metadata(checkpoint) == run / "model.json"
    controller = make_controller(str(checkpoint))
    assert isinstance(controller, SB3Controller) and controller.name == "ppo:tiny/ppo_128_steps"
    assert controller.action_mode == "guided_hold" and controller.normalizer is not None
    # The checkpoint's own statistics, not the final ones: they were saved at 128 agent-steps.
    final = SB3Controller(run / "model.zip")
    assert not np.allclose(controller.normalizer.obs_rms["obs"].mean, final.normalizer.obs_rms["obs"].mean)
    task = arena.task_for(controller, "tiny_loop")
    assert task is not None and task.team.n_robots == 2 and task.action_space("robot_0").shape == (3,)
    observations, _ = task.reset(seed=100_000)
    assert task.config.filter.update_only_when_moving  # the training task's filter, from model.json
    observations, _ = task.reset(seed=100_000)
    controller.reset(task, 100_000, observations)
    acted = controller.act(task, observations)
    batch = np.stack([observations[a] for a in task.agents])
    normalized = controller.normalizer.normalize_obs(actor_observation(controller.model.observation_space, batch))
    expected, _ = controller.model.predict(normalized, deterministic=True)
    raw, _ = controller.model.predict(actor_observation(controller.model.observation_space, batch), deterministic=True)
    np.testing.assert_array_equal(np.stack(list(acted.values())), expected)  # the statistics were applied ...
    assert not np.allclose(expected, raw)  # ... and they matter


def test_one_team_episode_is_one_sample(run: Path) -> None:
    controller = SB3Controller(run / "model.zip")
    entry = arena.evaluate([controller], ["tiny_loop"], [100_000, 100_001])[0]
    assert entry.team == 2 and len(entry.episodes) == 2 and entry.seeds == [100_000, 100_001] and entry.kind == "learned"


def test_missing_model_json_and_statistics_are_named(run: Path, tmp_path: Path) -> None:
    lone = tmp_path / "lone.zip"
    shutil.copy(run / "model.zip", lone)
    with pytest.raises(FileNotFoundError, match=r"no model.json for .*lone\.zip"):
        SB3Controller(lone)
    shutil.copy(run / "model.json", tmp_path / "model.json")  # it names vecnormalize.pkl, which is not there
    with pytest.raises(FileNotFoundError, match="trained with VecNormalize but its statistics"):
        SB3Controller(lone)


def test_first_seed_refuses_training_validation_and_derived_seeds(run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    meta = {"train_reset_seeds": [0, 3], "validation_seeds": [200_000, 200_001]}
    assert arena.held_out_violations(meta, [100_000, 100_001]) == []
    assert "training reset seeds 0..3" in arena.held_out_violations(meta, [2, 3, 4])[0]
    assert "[200001]" in arena.held_out_violations(meta, [200_001, 200_002])[0]
    assert "where training episodes draw" in arena.held_out_violations(meta, [2**30 + 5])[0]
    model = str(run / "model.zip")
    with pytest.raises(SystemExit):  # the run trained on reset seed 0
        arena.main(["--policies", model, "--first-seed", "0", "--episodes", "1", "--out", str(run / "arena")])
    assert "overlap the training reset seeds 0..0" in capsys.readouterr().err
    committed = make_controller(str(COMMITTED))
    with pytest.raises(ValueError, match=r"\[200003, 200004\] were used to select the model"):
        arena.check_held_out(committed, [200_003, 200_004])


def test_any_sb3_algorithm_from_model_json(tmp_path: Path) -> None:
    from stable_baselines3 import A2C

    from training.vec_env import MultiAgentVecEnv

    venv = MultiAgentVecEnv(train.task_arguments("tiny_loop", "guided"), n_copies=1)
    A2C("MlpPolicy", venv, n_steps=8, seed=0, device="cpu").learn(16).save(tmp_path / "model.zip")
    meta = {"scenario": "tiny_loop", "team": "single", "n_robots": 1, "action_mode": "guided", "algorithm": "A2C",
            "observation_version": 2, "train_reset_seeds": [0, 0]}
    (tmp_path / "model.json").write_text(json.dumps(meta))
    controller = SB3Controller(tmp_path / "model.zip")
    assert type(controller.model).__name__ == "A2C" and controller.name == f"a2c:{tmp_path.name}"
    assert len(arena.evaluate([controller], ["tiny_loop"], [100_000])[0].episodes) == 1
    (tmp_path / "model.json").write_text(json.dumps({**meta, "algorithm": "NoSuchAlgo"}))
    with pytest.raises(ValueError, match="unknown SB3 algorithm 'NoSuchAlgo'"):
        SB3Controller(tmp_path / "model.zip")


def test_paired_comparisons_against_every_scripted_strategy(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    seeds = list(range(100_000, 100_008))

    def episodes(error: float) -> list[dict[str, float]]:
        return [{"return": 10 - e, "mean_error_m": e, "max_error_m": 2 * e, "loop_time_s": 30 + e, "route_completion": 1.0,
                 "collisions": 0.0} for e in error + 0.01 * rng.standard_normal(len(seeds))]

    entries = [Entry("short_loop", "ppo:a", 3, episodes(0.10), 1.0, seeds, "learned"),
               Entry("short_loop", "master_slaves_3", 3, episodes(0.20), 1.0, seeds, "scripted"),
               Entry("short_loop", "single_robot", 1, episodes(0.10), 1.0, seeds, "scripted"),
               Entry("short_loop", "dead_reckoning", 1, episodes(0.50), 1.0, seeds[::-1], "scripted"),  # other seed order
               Entry("big_loop", "single_robot", 1, episodes(0.10), 1.0, seeds, "scripted")]
    markdown = write_leaderboard(entries, tmp_path)
    with (tmp_path / "paired.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert {(r["policy"], r["versus"]) for r in rows} == {("ppo:a", "master_slaves_3"), ("ppo:a", "single_robot")}
    error = next(r for r in rows if r["versus"] == "master_slaves_3" and r["metric"] == "mean_error_m")
    expected = stats.paired_difference([e["mean_error_m"] for e in entries[0].episodes],
                                       [e["mean_error_m"] for e in entries[1].episodes])
    assert float(error["difference"]) == pytest.approx(expected.difference.mean)
    assert float(error["ci_high"]) == pytest.approx(expected.difference.ci_high)
    assert expected.difference.ci_high < 0
    assert error["separated"] == "True" and error["policy_better"] == "8"
    assert "| short_loop | ppo:a | master_slaves_3 | mean_error_m (lower is better) |" in markdown
    assert "yes: policy better" in markdown
    reloaded = load_entries(tmp_path)
    assert [(e.policy, e.kind, e.seeds) for e in reloaded] == [(e.policy, e.kind, e.seeds) for e in entries]


def test_committed_model_scores_and_a_layout_mismatch_is_named() -> None:
    controller = make_controller(str(COMMITTED))
    assert isinstance(controller, SB3Controller) and controller.task_kwargs["observation_version"] == 0
    entry = arena.evaluate([controller], ["short_loop"], [100_000])[0]
    assert entry.episodes[0]["route_completion"] == 1.0 and entry.episodes[0]["mean_error_m"] < 0.5
    controller.meta = {**controller.meta, "observation_version": 1}
    with pytest.raises(ValueError, match=r"expects observations of size 103, the task short_loop_v0 .* gives size 115"):
        arena.task_for(controller, "short_loop")


def test_record_plays_a_saved_model_on_its_task(run: Path, tmp_path: Path) -> None:
    pytest.importorskip("imageio")
    from training.record import record

    frames = record("tiny_loop", str(run / "model.zip"), tmp_path / "episode.gif", seed=100_000, every=10, max_steps=20)
    assert frames == 3  # the reset frame, then steps 10 and 20
