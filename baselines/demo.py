"""The main job: one seeded episode of a scripted strategy, its error table and a PNG.

``python -m baselines.demo --scenario short_loop --strategy master_slaves --robots 3 --seed 0``

Runs the strategy until its tracked robots are back home (or ``--steps``), prints
per-robot localization error [m] and collisions, and writes the rendered last
frame (paths, particle clouds, true and estimated trajectories).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

import coopnav_env
from baselines import POLICIES, make_policy
from coopnav_env import SCENARIOS, get_scenario, make_parser


def main(argv: list[str] | None = None) -> None:
    parser = make_parser("demo", __doc__)
    parser.add_argument("--scenario", default="short_loop", choices=sorted(SCENARIOS), help="scenario (paths, obstacles, beacon)")
    parser.add_argument("--strategy", default="master_slaves", choices=sorted(POLICIES), help="scripted strategy")
    parser.add_argument("--robots", type=int, default=3, help="team size (master_slaves only: 2 or 3)")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (odd: clockwise)")
    parser.add_argument("--steps", type=int, default=3000, help="at most this many steps of 0.1 s")
    parser.add_argument("--out", type=Path, default=Path("out/demo.png"), help="PNG of the last frame")
    args = parser.parse_args(argv)
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    options = {"n_robots": args.robots} if args.strategy == "master_slaves" else {}
    policy = make_policy(args.strategy, get_scenario(args.scenario, clockwise=bool(args.seed % 2)), seed=args.seed, **options)
    env = coopnav_env.parallel_env(**policy.env_kwargs(args.seed, max_cycles=args.steps, render_mode="rgb_array"))
    observations, infos = env.reset(seed=args.seed)
    env.extra_render = coopnav_env.ReferencePaths([path.points for path in policy.reference_paths()])
    policy.bind(env)
    policy.reset(observations)
    errors: list[list[float]] = []
    while env.agents and not policy.done:
        observations, _, _, _, infos = env.step(policy.act(observations))
        errors.append([infos[a]["position_error"] for a in env.possible_agents])
    frame = env.render()
    table = np.asarray(errors)
    print(f"{args.strategy} on {args.scenario}, seed {args.seed}: {len(errors)} steps ({len(errors) * env.config.dt_s:.0f} s), "
          f"{env.config.filter.n_particles} particles per robot, {'back home' if policy.done else 'not back home'}")
    print(f"{'agent':<10}{'mean error [m]':>16}{'max error [m]':>16}{'final error [m]':>17}{'collisions':>12}")
    for i, agent in enumerate(env.possible_agents):
        row = table[:, i]
        print(f"{agent:<10}{row.mean():>16.3f}{row.max():>16.3f}{row[-1]:>17.3f}{infos[agent]['collisions']:>12d}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    import pygame

    assert frame is not None
    pygame.image.save(pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2))), str(args.out))
    print(f"wrote {args.out}")
    env.close()


if __name__ == "__main__":
    main()
