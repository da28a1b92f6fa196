"""Scripted baselines: each strategy completes a short scenario; none reads ground truth."""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np
import pytest

import coopnav_env
from baselines import POLICIES, make_policy
from baselines.experiments import EXTENSIONS, Setting, check_findings, run_metrics
from baselines.policy import ScriptedPolicy
from baselines.runner import run_episode
from coopnav_env import ConfigError
from coopnav_env.nav.paths import catmull_rom_closed, ellipse
from coopnav_env.tasks.scenarios import SCENARIOS, Scenario, get_scenario

FAST = {"filter": {"n_particles": 64}}


def tiny_scenario(clockwise: bool = False) -> Scenario:
    """A ~30 m loop and a propagator path: short enough for CI."""
    loop = catmull_rom_closed([(23, 18), (28, 15), (32, 18), (31, 23), (26, 24)])
    west = catmull_rom_closed([(17, 18), (12, 15), (8, 18), (9, 23), (14, 24)])
    return Scenario(
        "tiny", 40, 40, (20, 20), {"loop": loop, "scout_west": west, "propagator": ellipse((20, 20), 3.0, 2.0)},
        n_random_obstacles=2, clockwise=clockwise,
    )


@pytest.mark.parametrize("name,options", [
    ("single_robot", {}), ("opposite_directions", {}), ("master_slaves", {"n_robots": 2}),
    ("master_slaves", {"n_robots": 3}), ("propagator", {}), ("dead_reckoning", {}),
])
def test_strategy_closes_short_loop(name: str, options: dict[str, Any]) -> None:
    policy = make_policy(name, tiny_scenario(), **options)
    trace = run_episode(policy, seed=3, **FAST)
    metrics = run_metrics(Setting("t", "tiny", name, options), 3, trace, policy.reference_paths(), policy.tracked, 1)
    assert trace.policy_done_step is not None, "the policy never believed it closed its loop"
    assert metrics["closed"], metrics
    assert metrics["loops_completed"] >= 1
    assert metrics["collisions"] <= 2


def test_master_stops_and_slaves_leapfrog() -> None:
    policy = make_policy("master_slaves", tiny_scenario(), n_robots=3)
    trace = run_episode(policy, seed=1, **FAST)
    assert policy.stops >= 2  # the master stopped, slaves moved, the master resumed, more than once
    true = np.asarray(trace.true_poses)
    moving = np.linalg.norm(np.diff(true[:, :, :2], axis=0), axis=2) > 1e-3
    assert np.mean(moving.sum(axis=1) > 1) < 0.05  # one robot at a time (collision nudges aside)
    assert moving[:, 1].any() and moving[:, 2].any()


def test_propagator_staggers_the_scouts_and_meets_each_of_them() -> None:
    policy = make_policy("propagator", tiny_scenario())
    trace = run_episode(policy, seed=2, **FAST)
    true = np.asarray(trace.true_poses)
    late = policy.departure_step[policy.agents[2]]
    assert late > 50  # half a ~30 m loop at cruise speed
    moved = np.linalg.norm(true[:, 2, :2] - true[0, 2, :2], axis=1)
    assert moved[: late - 5].max() < 0.05 < moved[late + 20]  # the second scout waits, then leaves
    assert min(policy.meetings.values()) >= 1, policy.meetings  # every scout was met at its tip
    with pytest.raises(ValueError, match="stagger_frac"):
        make_policy("propagator", tiny_scenario(), stagger_frac=1.0)


def test_propagator_waits_at_the_planned_meeting_places_whatever_it_detected_elsewhere() -> None:
    scenario = tiny_scenario()
    policy = make_policy("propagator", scenario)
    run_episode(policy, seed=2, **FAST)
    own = scenario.path("propagator")
    for scout, role in zip(policy.agents[1:], ("loop", "scout_west"), strict=True):
        scout_path = scenario.path(role)
        tip = scout_path.points[int(np.argmin(own.distance_to(scout_path.points)))]
        # Detections on the way (a scout in sight at its start, a glimpse while driving) must not move it.
        assert policy.meeting_s[scout] == pytest.approx(own.nearest(tip)), scout
    assert min(policy.meetings.values()) >= 1, policy.meetings


def test_fusion_rules_come_from_the_config_and_survive_resets() -> None:
    policy = make_policy("propagator", tiny_scenario())
    env = coopnav_env.parallel_env(**policy.env_kwargs(0, **FAST))
    for seed in (0, 1):  # a second reset rebuilds the localizer: the roles must come back
        env.reset(seed=seed)
        assert env.localizer.fusion_rules == ["propagator", "scout", "scout"]
        assert env.localizer.propagators == [None, 0, 0]
    assert make_policy("master_slaves", tiny_scenario()).env_kwargs(0)["filter"]["update_only_when_moving"] is True


def test_reset_options_set_roles_that_persist() -> None:
    env = coopnav_env.parallel_env(n_robots=2, **FAST)
    env.reset(seed=0, options={"fusion_roles": ["propagator", ("scout", 0)]})
    env.reset(seed=1)
    assert env.localizer.fusion_rules == ["propagator", "scout"] and env.localizer.propagators == [None, 0]
    with pytest.raises(ConfigError, match="fusion_roles needs one entry per robot"):
        env.reset(options={"fusion_roles": ["all"]})


class _GuardedEnv:
    """Exposes only what ``bind`` may read; any other attribute (world, infos, localizer) raises."""

    def __init__(self, env: Any) -> None:
        self._env = env

    def __getattr__(self, name: str) -> Any:
        if name in ("config", "observation_layout", "possible_agents"):
            return getattr(self._env, name)
        raise AssertionError(f"policy touched env.{name}")


def _actions(policy: ScriptedPolicy, seed: int, corrupt: bool, steps: int = 300) -> list[np.ndarray]:
    env = coopnav_env.parallel_env(**policy.env_kwargs(seed, **FAST))
    observations, _ = env.reset(seed=seed)
    if corrupt:
        rng = np.random.default_rng(99)
        original = env._infos

        def corrupted(poses: np.ndarray) -> dict[str, Any]:
            infos = original(poses)
            for info in infos.values():
                info["true_pose"] = rng.normal(size=3) * 100
                info["position_error"] = -1.0
            return infos

        env._infos = corrupted  # type: ignore[method-assign]
    policy.bind(_GuardedEnv(env))
    policy.reset(observations)
    out = []
    for _ in range(steps):
        actions = policy.act(observations)
        out.append(np.concatenate([actions[a] for a in env.possible_agents]))
        observations, *_ = env.step(actions)
    return out


@pytest.mark.parametrize("name", ["single_robot", "opposite_directions", "master_slaves", "propagator", "random"])
def test_baselines_never_read_ground_truth(name: str) -> None:
    for method in ("act", "reset"):
        assert list(inspect.signature(getattr(POLICIES[name], method)).parameters) == ["self", "observations"]
    clean = _actions(make_policy(name, tiny_scenario(), seed=5), 5, corrupt=False)
    corrupted = _actions(make_policy(name, tiny_scenario(), seed=5), 5, corrupt=True)
    assert np.array_equal(np.asarray(clean), np.asarray(corrupted))
    assert np.abs(np.asarray(clean)).max() > 0.1  # the robots did move


def test_bundled_scenarios_are_feasible_and_directed() -> None:
    kmax = np.tan(0.5) / 0.5
    for name in SCENARIOS:
        ccw, cw = get_scenario(name), get_scenario(name, clockwise=True)
        assert ccw.path().signed_area() > 0 > cw.path().signed_area()
        for path in ccw.paths.values():
            assert np.abs(path.curvature()).max() < 0.8 * kmax
        for seed in range(3):
            kwargs = ccw.env_kwargs(seed, [ccw.start_pose()])
            random = kwargs["world"]["obstacles"][len(ccw.obstacles):]
            for obstacle in random:
                for path in ccw.paths.values():
                    assert path.distance_to(np.asarray(obstacle.center_m))[0] >= ccw.corridor_m + obstacle.radius_m
            coopnav_env.parallel_env(**kwargs).reset(seed=seed)  # start poses are free


def test_the_stretched_far_path_is_longer_as_far_from_the_beacon_and_feasible() -> None:
    # Issue 8's far path "long enough that both robots drift substantially before they first meet" (round 20).
    plain, long = get_scenario("far_loop"), get_scenario("far_loop", stretch=1.5)
    assert long.path().length == pytest.approx(1.5 * plain.path().length, rel=0.02)
    beacon = np.asarray(long.beacon_xy)
    for scenario in (plain, long):
        assert np.hypot(*(scenario.path().points[:, :2] - beacon).T).min() == pytest.approx(9.5, abs=0.01)
    assert long.width_m >= long.path().points[:, 0].max() + 5 and plain.width_m == 60
    assert long.paths["scout_west"].length == plain.paths["scout_west"].length
    assert get_scenario("far_loop", stretch=1.0).path().length == plain.path().length
    for bad in (0.9, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="stretch must be a finite number >= 1"):
            get_scenario("far_loop", stretch=bad)
    with pytest.raises(TypeError):
        get_scenario("big_loop", stretch=1.5)
    clockwise = get_scenario("far_loop", clockwise=True, stretch=1.5)
    assert clockwise.path().signed_area() < 0 < long.path().signed_area()
    coopnav_env.parallel_env(**long.env_kwargs(3, [long.start_pose()])).reset(seed=3)  # start pose free
    extension = {s.key: s for s in EXTENSIONS}["far_loop__opposite_directions+long"]
    assert extension.world(3).path().length == clockwise.path().length  # odd seeds clockwise


def test_findings_are_judged_by_paired_differences() -> None:
    rows = []
    for key, value in [("big_loop__single_robot", 5.0), ("big_loop__opposite_directions", 3.0),
                       ("big_loop__master_slaves_2", 2.0), ("big_loop__master_slaves_3", 1.0)]:
        for seed in range(5):
            # A shared per-seed offset far larger than the gaps: only pairing by seed separates them.
            rows.append({"setting": key, "seed": seed, "mean_error_m": value + 10.0 * seed, "max_error_m": value,
                         "loop_time_s": 10.0 * value})
    findings = {f["finding"]: f["holds"] for f in check_findings(rows)}
    assert findings["1a big loop error: single > first > second(2) > second(3)"]
    assert not findings["1b big loop time grows with team size under the second strategy (2 < 3 robots)"]


@pytest.mark.slow
def test_experiment_cli_writes_results_table_and_figures(tmp_path: Any) -> None:
    from baselines.experiments import main

    args = ["--quick", "--first-seed", "3", "--seeds", "1", "--preset", "paper", "--jobs", "1"]
    assert main([*args, "--only", "far_loop__single_robot", "--out", str(tmp_path)]) == 0
    table = (tmp_path / "tables.md").read_text()
    assert "far_loop | single_robot | 1 | 100%" in table and "preset `paper`" in table
    lines = (tmp_path / "results.csv").read_text().splitlines()
    head = "setting,scenario,policy,seed,closed,mean_error_m,max_error_m,loop_time_s,nees_median"
    assert len(lines) == 2 and lines[0].startswith(head)
    assert ",3," in lines[1] and ",paper,2048," in lines[1]  # the experiments' particle budget, recorded per run
    assert "2048 particles per robot" in table
    assert (tmp_path / "figures" / "traj_far_loop__single_robot.png").stat().st_size > 10_000
    # --resume reuses the saved run (same preset) instead of running it again; another preset is run afresh.
    assert main([*args, "--only", "far_loop__single_robot", "--out", str(tmp_path), "--resume"]) == 0
    assert "1 runs reused" in (tmp_path / "tables.md").read_text()
    consistent = [a if a != "paper" else "consistent" for a in args]
    assert main([*consistent, "--only", "far_loop__single_robot", "--out", str(tmp_path), "--resume"]) == 0
    assert "reused" not in (tmp_path / "tables.md").read_text()
    # A --filter override is a different experiment: run afresh, named in the table and recorded per run.
    wider = [*consistent, "--only", "far_loop__single_robot", "--out", str(tmp_path), "--resume", "--filter", "n_particles=256"]
    assert main(wider) == 0
    table = (tmp_path / "tables.md").read_text()
    assert "reused" not in table and "with n_particles=256" in table and "256 particles per robot" in table
    assert '"{""n_particles"": 256}"' in (tmp_path / "results.csv").read_text()
    assert main(wider) == 0 and "1 runs reused" in (tmp_path / "tables.md").read_text()


def test_loop_ends_only_back_home_with_the_beacon(monkeypatch) -> None:
    policy = make_policy("single_robot", tiny_scenario())
    env = coopnav_env.parallel_env(**policy.env_kwargs(0, **FAST))
    observations, _ = env.reset(seed=0)
    policy.bind(env)
    policy.reset(observations)
    monkeypatch.setattr(policy, "estimated_loops", lambda agent: 1.0)  # it believes the loop is closed
    blind = {a: o.copy() for a, o in observations.items()}
    blind["robot_0"][env.observation_layout.slices["beacon_detection"]] = 0.0
    policy.act(blind)
    assert not policy.done  # short of home: no beacon in sight, keep driving
    assert env.observation_layout.decode(observations["robot_0"]).sees_beacon
    for _ in range(19):  # 1.9 s with the beacon: the filter is still settling
        policy.act(observations)
    assert not policy.done
    policy.act(observations)
    assert policy.done


def test_demo_prints_per_robot_errors_and_writes_a_png(tmp_path, capsys) -> None:
    from baselines.demo import main

    out = tmp_path / "demo.png"
    main(["--scenario", "short_loop", "--strategy", "single_robot", "--steps", "150", "--out", str(out)])
    printed = capsys.readouterr().out
    assert "robot_0" in printed and "mean error [m]" in printed and "not back home" in printed
    assert out.stat().st_size > 5000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_experiment_filter_overrides_are_parsed_checked_and_refuse_the_preset() -> None:
    from baselines.experiments import parse_filter_overrides

    parsed = parse_filter_overrides(["n_particles=4096", "resampler=stratified", "roughening_scale=0.25"], "consistent")
    assert parsed == {"n_particles": 4096, "resampler": "stratified", "roughening_scale": 0.25}
    with pytest.raises(coopnav_env.ConfigError, match="no_such_key"):
        parse_filter_overrides(["no_such_key=1"], "consistent")
    with pytest.raises(coopnav_env.ConfigError, match="KEY=VALUE"):
        parse_filter_overrides(["n_particles"], "paper")
    with pytest.raises(coopnav_env.ConfigError, match="--preset"):
        parse_filter_overrides(["preset=paper"], "consistent")
    with pytest.raises(coopnav_env.ConfigError, match="n_particles"):
        parse_filter_overrides(["n_particles=0"], "consistent")


@pytest.mark.parametrize(("overrides", "expected"), [({}, 2048), ({"n_particles": 512}, 512)])
def test_every_experiment_run_builds_its_env_with_the_particle_budget(monkeypatch, tmp_path, overrides, expected) -> None:
    # The env an experiment runs gets the budget (not the scenarios' 256 for the training tasks), under the preset,
    # and --filter still overrides it.
    import baselines.experiments as experiments

    built: list[coopnav_env.EnvConfig] = []

    def capture(policy: ScriptedPolicy, seed: int, snapshot_every: int = 0, **env_overrides: Any) -> Any:
        built.append(coopnav_env.parallel_env(**policy.env_kwargs(seed, **env_overrides)).config)
        raise StopIteration

    monkeypatch.setattr(experiments, "run_episode", capture)
    setting = next(s for s in experiments.SETTINGS if s.key == "short_loop__master_slaves_3")
    with pytest.raises(StopIteration):
        experiments._job((setting, 0, str(tmp_path), False, "paper", overrides))
    assert built[0].filter.n_particles == expected and experiments.particle_budget(overrides) == expected
    assert built[0].filter.preset == "paper" and built[0].filter.likelihood == "paper"
    assert get_scenario("short_loop").filter["n_particles"] == 256  # the tasks keep theirs
