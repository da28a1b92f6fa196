"""The main job: a short seeded episode, per-robot localization error and a PNG.

``python -m coopnav_env.demo --seed 0 --steps 400 --out out/demo.png``

The robots drive a gentle weave (a fixed, open-loop command sequence: the
scripted navigation strategies live in ``baselines/``), so the run shows the
filters drifting away from the beacon and recovering near it.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

import coopnav_env


def weave_actions(n_robots: int, step: int) -> np.ndarray:
    """Open-loop ``(N, 2)`` actions: constant speed, slowly alternating steering."""
    phase = 2 * np.pi * (step / 200.0 + np.arange(n_robots) / max(n_robots, 1))
    return np.stack([np.full(n_robots, 0.6), 0.5 * np.sin(phase)], axis=1)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--robots", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("out/demo.png"))
    args = parser.parse_args(argv)
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    env = coopnav_env.parallel_env(n_robots=args.robots, max_cycles=args.steps, render_mode="rgb_array")
    env.reset(seed=args.seed)
    errors = np.zeros((args.steps, args.robots))
    infos: dict = {}
    for step in range(args.steps):
        actions = weave_actions(args.robots, step)
        _, _, _, _, infos = env.step({a: actions[i] for i, a in enumerate(env.possible_agents)})
        errors[step] = [infos[a]["position_error"] for a in env.possible_agents]
    frame = env.render()
    print(f"seed {args.seed}, {args.steps} steps of {env.config.dt_s} s, {env.config.filter.n_particles} particles per robot")
    print(f"{'agent':<10}{'mean error [m]':>16}{'max error [m]':>16}{'final error [m]':>17}{'collisions':>12}")
    for i, agent in enumerate(env.possible_agents):
        row = errors[:, i]
        print(f"{agent:<10}{row.mean():>16.3f}{row.max():>16.3f}{row[-1]:>17.3f}{infos[agent]['collisions']:>12d}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    import pygame

    assert frame is not None
    pygame.image.save(pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2))), str(args.out))
    print(f"wrote {args.out}")
    env.close()


if __name__ == "__main__":
    main()
