"""The package's layers, bottom first: each module may import only modules listed before it.

``tests/test_architecture.py`` enforces this order and ``docs/architecture.md``
is checked against it, so this list is the one place the architecture is stated.
"""

from __future__ import annotations

LAYERS: dict[str, tuple[str, ...]] = {
    "ground": ("config", "backend", "stats", "command_line", "layers"),
    "filter": (
        "fast_math", "kinematics", "kernels", "resample_kernels", "measurements", "terms", "resampling", "tempering",
        "particle_filter", "likelihood", "recovery", "intersection", "anchor_session", "provenance", "belief_fusion",
        "localization", "batch_kernels", "filter_bank",
    ),
    "sim": (
        "ray_kernel",
        "raycast",
        "bodies",
        "arena",
        "world",
        "detection_kernels",
        "sensors",
        "observation_kernel",
        "metrics_kernel",
        "observation",
        "engine",
        "rendering",
        "recording",
        "env",
        "vector_env",
        "sharded",
        "gym_vector",
    ),
    "nav": ("paths", "nav_kernels", "splines", "progress", "navigation"),
    "tasks": (
        "scenarios", "teams", "guided", "relay", "batch_task", "episode", "task_env", "task_vector_env", "single_agent",
        "registry", "big_loop_v0", "short_loop_v0", "daisy_v0", "far_loop_v0", "tiny_loop_v0",
    ),
    "api": ("__init__", "benchmark", "sim_benchmark"),
}
"""Layer name -> its modules in import order. ``ground`` and ``api`` modules sit at the package top."""

REPLAY_LAYERS: tuple[str, ...] = ("ground", "filter")
"""What the real-data replay (``coopnav_env/mrclam``) may import: the filter and what it stands on."""


def module_order() -> list[str]:
    """Every module as ``layer.module`` (``module`` alone at the top level), bottom first."""
    order: list[str] = []
    for layer, modules in LAYERS.items():
        order.extend(m if layer in ("ground", "api") else f"{layer}.{m}" for m in modules)
    return order
