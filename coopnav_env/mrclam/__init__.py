"""Replay of the project's particle filter on the UTIAS MRCLAM real-robot dataset.

``load_dataset`` reads one dataset, ``replay`` runs the batched particle filter
over it (modes ``"landmarks"``, ``"cooperative"``, ``"beacon_first"``) and
``score_all`` scores the estimates against motion capture. Command line:
``python -m coopnav_env.mrclam --help``. Results and the noise argument:
``docs/real-data.md``.
"""

from __future__ import annotations

from coopnav_env.mrclam.loader import (
    MrclamDataset,
    MrclamFormatError,
    RobotLog,
    default_data_dir,
    load_dataset,
    resolve_dataset_dir,
)
from coopnav_env.mrclam.metrics import RobotScore, score_all, summarize
from coopnav_env.mrclam.replay import MODES, ReplayConfig, ReplayResult, replay

__all__ = [
    "MODES",
    "MrclamDataset",
    "MrclamFormatError",
    "ReplayConfig",
    "ReplayResult",
    "RobotLog",
    "RobotScore",
    "default_data_dir",
    "load_dataset",
    "replay",
    "resolve_dataset_dir",
    "score_all",
    "summarize",
]
