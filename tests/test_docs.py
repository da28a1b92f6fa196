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
