"""Record one episode of any scripted or learned policy on a task to an mp4 or gif.

    coopnav record --scenario short_loop --policy scripted:master_slaves_3 --seed 0 --out out/episode.mp4
    coopnav record --scenario short_loop --policy models/short_loop_convoy3/model.zip --every 5 --out out/ppo.gif

Policies are named as in the arena (``random``, ``still``, ``route_follower``,
``scripted:<name>``, a ``model.zip``; ``@<team>:<n>`` picks the team). The frames show
time, a scale bar, a legend, particle clouds, true / estimated / reference paths, the
beacon's range and the detections.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from coopnav_env import SCENARIOS, make_parser, record_episode
from training.arena import task_for
from training.policies import make_controller


def record(
    scenario: str, policy: str, out: Path, seed: int = 0, every: int = 1, max_steps: int | None = None, fps: float | None = None
) -> int:
    """Write one episode of ``policy`` on ``scenario`` to ``out`` (``.mp4`` or ``.gif``); return the frame count.

    Raises:
        ValueError: if the policy cannot play on the scenario (e.g. a model trained on another task).
    """
    controller = make_controller(policy)
    env = task_for(controller, scenario, render_mode="rgb_array")
    if env is None:
        raise ValueError(f"policy {policy!r} does not play on scenario {scenario!r}")

    def on_reset(parallel_env: Any, observations: dict[str, Any]) -> None:
        controller.reset(parallel_env, seed, observations)

    return record_episode(
        env,
        lambda observations: controller.act(env, observations),
        out,
        seed=seed,
        max_steps=max_steps,
        fps=fps,
        on_reset=on_reset,
        every=every,
    )


def main(argv: list[str] | None = None) -> None:
    parser = make_parser("record", __doc__)
    parser.add_argument("--scenario", default="short_loop", choices=sorted(SCENARIOS), help="task scenario")
    parser.add_argument("--policy", default="scripted:master_slaves_3", help="arena policy name or path to model.zip")
    parser.add_argument("--seed", type=int, default=0, help="episode seed")
    parser.add_argument("--out", type=Path, default=Path("out/episode.mp4"), help="video file: .mp4 or .gif")
    parser.add_argument("--every", type=int, default=1, help="keep one frame in this many steps (time-lapse)")
    parser.add_argument("--max-steps", type=int, default=None, help="stop after this many steps (default: episode end)")
    parser.add_argument("--fps", type=float, default=None, help="frames per second (default: real time, 1 / dt)")
    args = parser.parse_args(argv)
    frames = record(args.scenario, args.policy, args.out, args.seed, args.every, args.max_steps, args.fps)
    print(f"wrote {frames} frames to {args.out}")


if __name__ == "__main__":
    main()
