"""Shared fixtures: small, fast environment configurations."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

SMALL = {"n_robots": 3, "max_cycles": 200, "filter": {"n_particles": 128}, "sensors": {"n_rays": 16}}


@pytest.fixture
def small_config() -> dict:
    """A 3-robot configuration with few particles and rays, for quick API checks."""
    return {k: (dict(v) if isinstance(v, dict) else v) for k, v in SMALL.items()}
