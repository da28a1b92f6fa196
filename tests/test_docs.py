"""Docs move with the code: the env card and the configuration reference."""

from __future__ import annotations

import dataclasses
import inspect
from pathlib import Path

import coopnav_env
from coopnav_env.config import BeaconConfig, EnvConfig, FilterConfig, RobotConfig, SensorConfig, WorldConfig

DOCS = Path(__file__).resolve().parents[1] / "docs"
CARD_SECTIONS = [
    "Description",
    "Action Space",
    "Observation Space",
    "Rewards",
    "Starting State",
    "Episode End",
    "Arguments",
    "Version History",
]


def test_env_class_carries_the_gymnasium_style_card() -> None:
    doc = inspect.getdoc(coopnav_env.CoopNavEnv) or ""
    positions = [doc.index(f"## {section}") for section in CARD_SECTIONS]
    assert positions == sorted(positions)


def test_docs_env_md_repeats_the_card_verbatim() -> None:
    text = (DOCS / "env.md").read_text()
    doc = inspect.getdoc(coopnav_env.CoopNavEnv) or ""
    card = doc[doc.index("## Description") :]
    assert card in text


def test_every_config_key_is_documented() -> None:
    text = (DOCS / "env.md").read_text()
    for cls in (EnvConfig, RobotConfig, SensorConfig, BeaconConfig, WorldConfig, FilterConfig):
        for field in dataclasses.fields(cls):
            assert f"| `{field.name}` |" in text, f"{cls.__name__}.{field.name} missing from docs/env.md"


def _documented_keys(path: Path, heading: str) -> set[str]:
    text = path.read_text()
    section = text[text.index(heading) :]
    section = section[: section.find("\n## ", 1)] if "\n## " in section[1:] else section
    return {line.split("`")[1] for line in section.splitlines() if line.startswith("| `")}


def test_info_keys_are_documented_exactly() -> None:
    from coopnav_env import INFO_KEYS, TASK_INFO_KEYS

    env = coopnav_env.parallel_env(n_robots=2, filter={"n_particles": 16}, sensors={"n_rays": 8})
    _, infos = env.reset(seed=0)
    assert _documented_keys(DOCS / "env.md", "## Info keys") == set(INFO_KEYS) == set(infos["robot_0"])
    assert _documented_keys(DOCS / "tasks.md", "## Info keys") == set(TASK_INFO_KEYS) - set(INFO_KEYS)
