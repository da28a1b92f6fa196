"""The ``coopnav`` command: subcommands listed, defaults in every help, each one runs on a tiny budget."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from training.cli import SUBCOMMANDS, main

MRCLAM = Path(os.environ.get("COOPNAV_MRCLAM_DIR", Path(__file__).resolve().parents[2] / "shared" / "data" / "mrclam"))


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int | str | None, str]:
    try:
        status: int | str | None = main(argv)
    except SystemExit as stop:
        status = stop.code
    return status, capsys.readouterr().out


def test_top_level_help_lists_every_subcommand_and_the_version(capsys: pytest.CaptureFixture[str]) -> None:
    status, out = run(["--help"], capsys)
    assert status == 0
    for name in ("demo", "experiments", "train", "arena", "bench", "mrclam", "record"):
        assert name in SUBCOMMANDS and name in out
    status, out = run(["--version"], capsys)
    assert status == 0 and out.startswith("coopnav_env ")


def test_unknown_subcommand_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["fly"])
    assert stop.value.code == 2
    assert "invalid choice: 'fly'" in capsys.readouterr().err


@pytest.mark.parametrize("subcommand", sorted(SUBCOMMANDS))
def test_every_subcommand_help_names_itself_and_shows_defaults(subcommand: str, capsys: pytest.CaptureFixture[str]) -> None:
    if subcommand == "rllib":
        pytest.importorskip("ray", reason="the rllib extra lives in its own venv (scripts/setup_rllib.sh)")
    status, out = run([subcommand, "--help"], capsys)
    assert status == 0
    assert out.startswith(f"usage: coopnav {subcommand} ")
    assert "--version" in out
    if subcommand != "plot-curve":  # its options all default to values worth showing too
        assert "(default:" in out


def test_choices_are_validated(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["train", "--scenario", "moon"], ["record", "--scenario", "moon"], ["demo", "--strategy", "moon"]):
        with pytest.raises(SystemExit) as stop:
            main(argv)
        assert stop.value.code == 2
        assert "invalid choice: 'moon'" in capsys.readouterr().err


def test_demo_and_record_run_on_a_tiny_budget(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    status, out = run(["demo", "--scenario", "short_loop", "--steps", "30", "--out", str(tmp_path / "demo.png")], capsys)
    assert status == 0 and (tmp_path / "demo.png").stat().st_size > 0
    video = tmp_path / "episode.gif"
    status, out = run(["record", "--scenario", "tiny_loop", "--policy", "route_follower", "--max-steps", "6",
                       "--every", "2", "--out", str(video)], capsys)
    assert status == 0 and "wrote 4 frames" in out and video.stat().st_size > 0


@pytest.mark.slow
def test_train_arena_and_benchmarks_run_on_a_tiny_budget(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run_dir = tmp_path / "run"
    status, _ = run(["train", "--scenario", "tiny_loop", "--n-robots", "1", "--timesteps", "256", "--n-envs", "1",
                     "--checkpoint-every", "128", "--no-progress-bar", "--out", str(run_dir)], capsys)
    assert status == 0 and (run_dir / "model.zip").exists()
    status, _ = run(["arena", "--scenario", "tiny_loop", "--policies", "still", str(run_dir / "model.zip"),
                     "--episodes", "1", "--out", str(tmp_path / "arena")], capsys)
    assert status == 0 and (tmp_path / "arena" / "leaderboard.csv").exists()
    assert run(["bench", "--pairs", "1"], capsys)[0] == 2  # an interval needs two pairs: refused before any timing
    status, out = run(["bench", "--steps", "20", "--sweep-steps", "10", "--envs", "1", "2", "--vector-steps", "8",
                       "--workers", "2", "--pairs", "0"], capsys)
    figures = json.loads(out)
    assert "paired_ratio_to_mpe2" not in figures
    assert status == 0 and figures["default_config"]["steps_per_s"] > 0
    assert figures["batched"]["sharded"]["workers"] == 2 and figures["batched"]["sharded"]["default_config"]["2"] > 0
    bench = ["train-bench", "--scenario", "tiny_loop", "--n-robots", "1", "--timesteps", "128", "--n-envs", "1"]
    status, out = run(bench, capsys)
    ppo = json.loads(out)
    assert status == 0 and ppo["agent_steps_per_s"] > 0 and ppo["warm_up_steps"] == 3 and ppo["warm_up_s"] >= 0
    assert ppo["timesteps"] >= 128  # the warm-up steps are not PPO's: learn() still runs its own budget
    curve = tmp_path / "curve.png"
    status, _ = run(["plot-curve", str(curve), str(run_dir)], capsys)
    assert status == 0 and curve.stat().st_size > 0
    experiments = tmp_path / "experiments"
    status, _ = run(["experiments", "--quick", "--seeds", "1", "--jobs", "1", "--only", "short_loop__master_slaves_3",
                     "--out", str(experiments)], capsys)
    assert status == 0 and (experiments / "results.csv").read_text().startswith("setting,scenario,policy,seed,closed")


@pytest.mark.skipif(not MRCLAM.exists(), reason="MRCLAM data not found")
def test_mrclam_runs_on_a_stretch_of_the_data(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    status, out = run(["mrclam", "--data", str(MRCLAM), "--mode", "landmarks", "--particles", "50", "--end", "20",
                       "--no-plots", "--json", "--quiet", "--out", str(tmp_path)], capsys)
    assert status == 0
    assert 0 < json.loads(out)["summary"]["landmarks"]["rmse_m"] < 1.0


@pytest.mark.slow
@pytest.mark.skipif(not MRCLAM.exists(), reason="MRCLAM data not found")
def test_mrclam_kidnap_and_calibration_run_on_few_particles(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    status, out = run(["mrclam-kidnap", "--data", str(MRCLAM), "--particles", "50", "--out", str(tmp_path)], capsys)
    assert status == 0 and "with recovery" in json.loads(out) and (tmp_path / "mrclam_recovery.png").exists()
    status, out = run(["mrclam-calibrate", "--data", str(MRCLAM), "--modes", "landmarks", "--seeds", "0", "--particles", "50"],
                      capsys)
    assert status == 0 and len(json.loads(out)["folds"]) == 2
