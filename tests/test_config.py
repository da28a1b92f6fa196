from __future__ import annotations

import pytest

import coopnav_env
from coopnav_env.config import FILTER_PRESETS, CircleObstacle, ConfigError, EnvConfig, FilterConfig, PolygonObstacle, build_config


def test_defaults_are_the_documented_ones() -> None:
    config = build_config()
    assert config.n_robots == 3
    assert config.filter.n_particles == 1024
    assert config.sensors.n_rays == 64
    assert config.filter.fusion == "beacon_first"


def test_unknown_top_level_key_is_named_with_the_valid_ones() -> None:
    with pytest.raises(ConfigError, match=r"unknown config key\(s\) \['n_robot'\].*valid keys: \[.*'n_robots'"):
        coopnav_env.parallel_env(n_robot=2)


def test_unknown_nested_key_names_its_section() -> None:
    with pytest.raises(ConfigError, match=r"\['particles'\] in section 'filter'.*'n_particles'"):
        coopnav_env.parallel_env(filter={"particles": 10})


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"filter": {"n_particles": 0}}, "filter.n_particles"),
        ({"sensors": {"range_max_m": -1.0}}, "sensors.range_max_m"),
        ({"beacon": {"range_m": 0.0}}, "beacon.range_m"),
        ({"n_robots": 0}, "n_robots"),
        ({"n_robots": 14}, "more than fits"),
        ({"dt_s": float("nan")}, "dt_s"),
        ({"filter": {"fusion": "magic"}}, "filter.fusion"),
        ({"filter": {"likelihood": "cauchy"}}, "filter.likelihood"),
        ({"robot": {"max_steering_rad": 2.0}}, "max_steering_rad"),
        ({"sensors": {"n_rays": 15}}, "even"),
        ({"start_poses": ((1.0, 1.0, 0.0),)}, "start_poses has 1 poses"),
        ({"beacon": {"position_m": (100.0, 1.0)}}, "outside the arena"),
        ({"render_mode": "ascii"}, "render_mode"),
        ({"filter": {"session_follows_moves": "yes"}}, "filter.session_follows_moves must be a bool"),
        ({"filter": {"injection": 1}}, "filter.injection must be a bool"),
        ({"filter": {"teammate_second_order": "on"}}, "filter.teammate_second_order must be a bool"),
    ],
)
def test_impossible_values_raise_precise_errors(overrides: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        build_config(**overrides)


def test_lists_become_tuples_and_config_is_frozen() -> None:
    config = build_config(n_robots=2, start_poses=[[7.0, 9.0, 0.0], [7.0, 11.0, 0.0]])
    assert config.start_poses == ((7.0, 9.0, 0.0), (7.0, 11.0, 0.0))
    with pytest.raises(AttributeError):
        config.n_robots = 4  # type: ignore[misc]


def test_overrides_merge_into_an_existing_config() -> None:
    base = build_config(filter={"n_particles": 64})
    merged = build_config(base, filter={"fusion": "all"})
    assert merged.filter.n_particles == 64 and merged.filter.fusion == "all"
    with pytest.raises(ConfigError, match="unknown"):
        build_config(base, bogus=1)


def test_the_filter_defaults_are_the_consistent_preset() -> None:
    # An env built without a preset and one built with preset="consistent" must run the same filter.
    defaults = FilterConfig()
    assert all(getattr(defaults, key) == value for key, value in FILTER_PRESETS["consistent"].items())
    assert build_config().filter == build_config(filter={"preset": "consistent"}).filter == defaults


def test_the_presets_session_options_do_not_stand_in_the_way_of_another_combination() -> None:
    # The consistent preset's link fading and multiplied sessions act only where links and sessions exist; asking
    # for another combination under it must not need them switched off by hand, in any way of building a config.
    for combination in ("product", "intersection", "adaptive"):
        assert build_config(filter={"teammate_combination": combination}).filter.teammate_combination == combination
        assert build_config(build_config(), filter={"teammate_combination": combination}).filter.links_fade_with_updates
        assert FilterConfig(teammate_combination=combination).unlinked_sessions_multiply


def test_obstacles_are_validated() -> None:
    with pytest.raises(ConfigError, match="convex"):
        PolygonObstacle(((0.0, 0.0), (1.0, 1.0), (1.0, 0.0)))  # clockwise
    with pytest.raises(ConfigError, match="radius_m"):
        CircleObstacle((1.0, 1.0), -1.0)
    assert isinstance(EnvConfig(world=build_config().world), EnvConfig)
