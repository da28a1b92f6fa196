"""PPO training with parameter sharing over all robots, with an optional centralized critic.

    python -m training.train --scenario tiny_loop --action-mode guided --timesteps 50000 \\
        --n-envs 2 --seed 0 --out runs/tiny

``--critic local`` (default) is plain parameter sharing: actor and critic read the robot's own
observation. ``--critic central`` is MAPPO-style: the shared actor reads the robot's observation,
the critic also the task's privileged ``state()`` (:mod:`training.central_critic`).
``--normalize`` wraps the env in SB3's ``VecNormalize`` (observations and rewards) and saves its
statistics beside every checkpoint, which the arena applies.

Writes ``DIR/model.zip`` (final weights), ``DIR/model.json`` (task, team, mode, algorithm, critic,
observation version, training seeds, reward, code version: what the arena needs to rebuild the
task and keep its seeds held out), ``DIR/vecnormalize.pkl`` (with ``--normalize``),
``DIR/checkpoints/`` and tensorboard logs under ``DIR/tb/`` (SB3's and the team metrics, ``team/``).

``--imitate relay`` first clones the relay reference controller into the fresh policy
(:mod:`training.imitate`; ``--imitate-*`` set its DAgger rounds) and saves the clone as the checkpoint of
step 0 (``DIR/checkpoints/ppo_0_steps.zip``); PPO then fine-tunes it (``--timesteps 0``: the clone only).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

import coopnav_env
from coopnav_env import ACTION_MODES, SCENARIOS, TEAMS, RewardConfig, make_parser
from coopnav_env.sim.sharded import vector_env_of
from coopnav_env.tasks.guided import HOLD_THRESHOLD, MIN_HOLD_S, OBSERVATION_VERSION
from coopnav_env.tasks.task_vector_env import VectorCoopNavTaskEnv
from training.batched_vec_env import BatchedVecEnv
from training.central_critic import CentralCriticPolicy
from training.imitate import IMITATION_TEACHERS, clone, relay_teacher
from training.metrics import AgentStepProgressBar, TeamMetricsCallback
from training.vec_env import MultiAgentVecEnv

# Small MLP, short rollouts: the env costs ~1 ms per team step, so PPO updates should stay cheap.
PPO_DEFAULTS: dict[str, Any] = {
    "n_steps": 256,
    "batch_size": 256,
    "n_epochs": 5,
    "learning_rate": 3e-4,
    "gamma": 0.995,  # loops take 400-1000 steps: a longer horizon values stopping for a teammate
    "gae_lambda": 0.95,
    "ent_coef": 0.0,
    "clip_range": 0.2,
    "policy_kwargs": {"net_arch": [64, 64]},
}
CRITICS = ("local", "central")
VECNORMALIZE_FILE = "vecnormalize.pkl"  # beside model.zip; checkpoints: ppo_vecnormalize_<steps>_steps.pkl


def single_thread_numba() -> None:
    """Run the env's numba kernels on one thread while torch trains.

    numba's OpenMP pool sets the process's OpenMP thread count at every threaded kernel
    launch, and torch then runs its small matrix products on that many threads too: a
    batched env of 32 x 3 robots trained at 267 agent-steps/s instead of 2,061 (measured,
    docs/benchmarks.md). One thread for both is what 2 cores shared by env and learner afford.
    """
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a core dependency
        return
    numba.set_num_threads(1)


def task_arguments(
    scenario_name: str, action_mode: str, n_robots: int | None = None, team: str | None = None,
    reward: RewardConfig | None = None, **overrides: Any,
) -> dict[str, Any]:
    """Arguments of :class:`coopnav_env.CoopNavTaskEnv`; the default team is ``single`` (``convoy`` for n > 1).

    ``overrides`` are further task arguments (``max_cycles``, ``min_hold_s``, env sections).
    """
    team = team or ("convoy" if (n_robots or 1) > 1 else "single")
    return {"scenario": scenario_name, "team": team, "n_robots": n_robots, "action_mode": action_mode, "reward": reward,
            **overrides}


def make_model(
    scenario_name: str,
    action_mode: str,
    n_envs: int,
    seed: int,
    n_robots: int | None = None,
    team: str | None = None,
    subprocess: bool = False,
    tensorboard_log: str | None = None,
    reward: RewardConfig | None = None,
    init_from: str | Path | None = None,
    critic: str = "local",
    normalize: bool = False,
    task_overrides: dict[str, Any] | None = None,
    batched: bool = False,
    log_std: float | None = None,
    workers: int = 1,
    action_mean: tuple[float, ...] | None = None,
    **ppo_overrides: Any,
) -> PPO:
    """A seeded PPO model on a fresh :class:`MultiAgentVecEnv` (env seeds ``seed .. seed + n_envs - 1``).

    ``reward`` shapes the *training* reward only (the arena always scores with the default
    :class:`RewardConfig`); ``init_from`` continues from saved weights (and its ``VecNormalize``
    statistics beside it, if any); ``critic`` is ``local`` or ``central`` (see the module docstring).
    ``batched`` steps the copies as one task vector env (:class:`training.batched_vec_env.BatchedVecEnv`,
    env seeds ``env_seed(seed, k)``; the central critic reads its ``privileged_state``), split across ``workers``
    processes if > 1 (the same numbers, :mod:`coopnav_env.sim.sharded`). ``log_std`` sets the Gaussian policy's log
    standard deviation of every action component, after loading ``init_from`` or on a fresh policy
    started with ``action_mean`` (a fine-tune that explores less acts closer to its deterministic mean,
    which the arena scores). ``action_mean`` starts a fresh policy at a fixed action: the action head's
    weights are zeroed and its bias set, so the untrained policy's mean is exactly that action whatever
    it observes (guided ``(1, 0)``: the route follower), and PPO learns departures from it
    (a kickstart from a scripted behaviour, as residual policy learning starts from its base controller).
    """
    if critic not in CRITICS:
        raise ValueError(f"critic must be one of {CRITICS}, got {critic!r}")
    if init_from is not None and action_mean is not None:
        raise ValueError("action_mean starts a fresh policy; a model continued with init_from keeps its own")
    torch.set_num_threads(1)
    single_thread_numba()
    task_kwargs = task_arguments(scenario_name, action_mode, n_robots, team, reward, **(task_overrides or {}))
    central = critic == "central"
    if batched and subprocess:
        raise ValueError("batched training runs its envs in worker processes of its own (--workers), not --subprocess")
    if workers != 1 and not batched:
        raise ValueError(f"workers={workers} needs batched=True (--batched): the per-copy adapter has --subprocess")
    if batched:
        shards = vector_env_of(VectorCoopNavTaskEnv, n_envs, workers, with_state=central, **task_kwargs)
        base: Any = BatchedVecEnv(shards, central_state=central)
    else:
        base = MultiAgentVecEnv(task_kwargs, n_copies=n_envs, subprocess=subprocess, central_state=central)
    venv: Any = VecMonitor(base)
    if normalize:
        stats = None if init_from is None else Path(init_from).with_name(VECNORMALIZE_FILE)
        venv = VecNormalize.load(str(stats), venv) if stats is not None and stats.exists() else VecNormalize(venv)
    if init_from is not None:
        # A continued run keeps the saved PPO settings except a discount or learning rate given here.
        changed = {key: ppo_overrides[key] for key in ("gamma", "learning_rate") if ppo_overrides.get(key) is not None}
        model = PPO.load(init_from, env=venv, device="cpu", tensorboard_log=tensorboard_log, seed=seed, **changed)
        model.set_random_seed(seed)
    else:
        if log_std is not None and action_mean is None:
            raise ValueError("log_std applies to a model continued with init_from or started with action_mean")
        kwargs = {**PPO_DEFAULTS, **{k: v for k, v in ppo_overrides.items() if v is not None}}
        policy: Any = CentralCriticPolicy if central else "MlpPolicy"
        model = PPO(policy, venv, seed=seed, verbose=0, device="cpu", tensorboard_log=tensorboard_log, **kwargs)
        if action_mean is not None:
            start_at_action(model, action_mean)
    if log_std is not None:
        with torch.no_grad():
            model.policy.log_std.fill_(log_std)
    return model


def start_at_action(model: PPO, action_mean: tuple[float, ...]) -> None:
    """Make a fresh Gaussian policy's mean ``action_mean`` for every observation.

    Raises:
        ValueError: if ``action_mean`` does not have one finite value per action component in [-1, 1].
    """
    head = model.policy.action_net
    assert isinstance(head, torch.nn.Linear)  # SB3's Gaussian head for a Box action space
    size = head.out_features
    values = np.asarray(action_mean, dtype=np.float64)
    if values.shape != (size,) or not np.all(np.isfinite(values)) or np.any(np.abs(values) > 1):
        raise ValueError(f"action_mean needs {size} finite values in [-1, 1] (one per action component), got {action_mean!r}")
    with torch.no_grad():
        head.weight.zero_()
        head.bias.copy_(torch.as_tensor(values, dtype=head.bias.dtype))


def code_version() -> dict[str, str | None]:
    """The package version and, in a git checkout, the commit (``+dirty`` with uncommitted changes)."""
    root = Path(coopnav_env.__file__).resolve().parents[1]
    try:
        commit = subprocess.run(["git", "describe", "--always", "--dirty=+dirty"], cwd=root, capture_output=True,
                                text=True, timeout=10, check=True).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {"package": coopnav_env.__version__, "commit": commit}


def metadata(args: argparse.Namespace, model: PPO, seconds: float) -> dict[str, Any]:
    """``model.json``: everything the arena needs to rebuild the task and keep its seeds held out."""
    venv = model.get_env()
    assert venv is not None
    return {
        "scenario": args.scenario,
        "n_robots": venv.get_attr("team")[0].n_robots,
        "team": venv.get_attr("team")[0].name,
        "action_mode": args.action_mode,
        "task_kwargs": model_task_kwargs(args),
        "observation_version": OBSERVATION_VERSION,
        "algorithm": "PPO",
        "critic": args.critic,
        "vecnormalize": VECNORMALIZE_FILE if args.normalize else None,
        "seed": args.seed,
        "n_envs": args.n_envs,
        "train_reset_seeds": train_reset_seeds(args),  # later episodes continue these RNG streams
        "validation_seeds": [],  # seeds a selection among checkpoints used (training.arena refuses them too)
        "timesteps": int(model.num_timesteps),
        "wall_time_s": round(seconds, 1),
        "training_reward": dataclasses.asdict(training_reward(args)),
        "init_from": None if args.init_from is None else str(args.init_from),
        "init_log_std": args.init_log_std,
        "init_action_mean": args.init_action_mean,
        "imitation": getattr(args, "imitation_report", None),  # the kickstart's clone (training.imitate), if any
        # The rollout size and minibatch the run used (``--n-steps`` overrides the default).
        "ppo": {**{k: v for k, v in PPO_DEFAULTS.items() if k != "policy_kwargs"},
                "n_steps": int(model.n_steps), "batch_size": int(model.batch_size), "gamma": float(model.gamma),
                "learning_rate": float(model.learning_rate) if not callable(model.learning_rate) else None},
        "code_version": code_version(),
    }


def training_reward(args: argparse.Namespace) -> RewardConfig:
    """The reward PPO trains on: the competition's with ``--error-weight`` and ``--error-reference``."""
    return RewardConfig(error_weight_per_m=args.error_weight, error_reference_m=args.error_reference)


def train_reset_seeds(args: argparse.Namespace) -> list[int]:
    """The lowest and highest reset seed of the training copies (``--batched``: ``env_seed(seed, k)``)."""
    if getattr(args, "batched", False):
        seeds = [coopnav_env.env_seed(args.seed, k) for k in range(args.n_envs)]
        return [min(seeds), max(seeds)]
    return [args.seed, args.seed + args.n_envs - 1]


def model_task_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """Task arguments beyond scenario, team and mode that the arena must rebuild too (``model.json``)."""
    overrides: dict[str, Any] = {}
    if args.action_mode == "guided_hold":
        overrides.update(min_hold_s=args.min_hold_s, hold_threshold=args.hold_threshold)
    if args.max_wait_s is not None:  # the rule the policy acts under: the arena must apply it too
        overrides["max_wait_s"] = args.max_wait_s
    if args.max_offset_m is not None:  # what a_offset = 1 means: part of the action the policy learned
        overrides["max_offset_m"] = args.max_offset_m
    if args.update_only_when_moving:  # part of the team: a holding robot's belief stays put
        overrides["filter"] = {"update_only_when_moving": True}
    return overrides


def main(argv: list[str] | None = None) -> None:
    parser = make_parser("train", __doc__)
    parser.add_argument("--scenario", default="tiny_loop", choices=sorted(SCENARIOS), help="task scenario")
    parser.add_argument("--n-robots", type=int, default=None, help="team size (default: the scenario's)")
    parser.add_argument("--team", default=None, choices=sorted(TEAMS), help="team layout (default: the scenario's)")
    parser.add_argument("--action-mode", choices=ACTION_MODES, default="guided")
    parser.add_argument("--critic", choices=CRITICS, default="local", help="local: parameter sharing; central: MAPPO")
    parser.add_argument("--normalize", action="store_true", help="VecNormalize observations and rewards")
    parser.add_argument("--min-hold-s", type=float, default=MIN_HOLD_S, help="guided_hold: shortest beacon hold [s]")
    parser.add_argument("--hold-threshold", type=float, default=HOLD_THRESHOLD, help="guided_hold: a_hold above this holds")
    parser.add_argument("--max-wait-s", type=float, default=None,
                        help="guided modes: longest standstill of a robot [s], then it drives for --min-hold-s")
    parser.add_argument("--max-offset-m", type=float, default=None,
                        help="guided modes: lateral offset from the route at a_offset = 1 [m] (default: the task's 1 m)")
    parser.add_argument("--update-only-when-moving", action="store_true",
                        help="filters reweight only while their robot moves (a held beacon's belief stays put)")
    parser.add_argument("--timesteps", type=int, default=50_000, help="agent-steps (all slots) to train")
    parser.add_argument("--n-envs", type=int, default=2, help="task copies")
    parser.add_argument("--seed", type=int, default=0, help="seed of PPO and of the training reset seeds")
    parser.add_argument("--out", type=Path, default=Path("runs/ppo"), help="run folder: model, checkpoints, logs")
    parser.add_argument("--subprocess", action="store_true", help="run task copies in subprocesses")
    parser.add_argument("--batched", action="store_true", help="step the task copies as one batched task vector env")
    parser.add_argument("--workers", type=int, default=1,
                        help="with --batched: processes the copies are split across (same numbers, more cores)")
    parser.add_argument("--checkpoint-every", type=int, default=50_000, help="agent-steps between checkpoints")
    parser.add_argument("--no-progress-bar", action="store_true")
    default_weight = RewardConfig.error_weight_per_m
    parser.add_argument("--error-weight", type=float, default=default_weight, help="training reward only [1/m/step]")
    parser.add_argument("--error-reference", type=float, default=0.0,
                        help="training reward only: the error term counts error above this [m] (see RewardConfig)")
    parser.add_argument("--init-from", type=Path, default=None, help="continue from this model.zip")
    parser.add_argument("--init-log-std", type=float, default=None,
                        help="with --init-from or --init-action-mean: set the policy's log standard deviation")
    parser.add_argument("--init-action-mean", type=float, nargs="+", default=None,
                        help="start a fresh policy at this action for every observation (guided 1 0: the route follower)")
    parser.add_argument("--imitate", choices=IMITATION_TEACHERS, default=None,
                        help="clone this reference controller into the fresh policy before PPO (training.imitate)")
    parser.add_argument("--imitate-handoff", type=float, default=1.0, help="--imitate relay: the relay's handoff laps")
    parser.add_argument("--imitate-steps", type=int, default=2000, help="--imitate: vector steps per DAgger round")
    parser.add_argument("--imitate-rounds", type=int, default=6,
                        help="--imitate: DAgger rounds (1: teacher only; 3 left one clone in two stalling, docs/training.md)")
    parser.add_argument("--imitate-epochs", type=int, default=10, help="--imitate: passes over the labels per round")
    parser.add_argument("--imitate-noise", type=float, default=0.2, help="--imitate: noise std on the driven actions")
    parser.add_argument("--n-steps", type=int, default=PPO_DEFAULTS["n_steps"], help="PPO rollout steps per slot")
    parser.add_argument("--learning-rate", type=float, default=None,
                        help=f"PPO's Adam step (default {PPO_DEFAULTS['learning_rate']}; with --init-from: the saved model's)")
    parser.add_argument("--gamma", type=float, default=None,
                        help=f"PPO discount (default {PPO_DEFAULTS['gamma']}; with --init-from: the saved model's)")
    args = parser.parse_args(argv)
    if args.imitate is not None and (args.init_from is not None or args.init_action_mean is not None):
        raise SystemExit("--imitate starts a fresh policy: not with --init-from or --init-action-mean")
    args.out.mkdir(parents=True, exist_ok=True)
    reward = training_reward(args)
    model = make_model(
        args.scenario, args.action_mode, args.n_envs, args.seed, args.n_robots, args.team, args.subprocess,
        str(args.out / "tb"), reward, args.init_from, critic=args.critic, normalize=args.normalize,
        task_overrides=model_task_kwargs(args), batched=args.batched,
        log_std=None if args.imitate else args.init_log_std, workers=args.workers,
        action_mean=None if args.init_action_mean is None else tuple(args.init_action_mean),
        n_steps=args.n_steps, batch_size=min(PPO_DEFAULTS["batch_size"], args.n_steps * args.n_envs), gamma=args.gamma,
        learning_rate=args.learning_rate,
    )
    venv = model.get_env()
    assert venv is not None
    if args.imitate is not None:
        start = time.perf_counter()
        report = clone(model, relay_teacher(venv, args.imitate_handoff), f"relay:{args.imitate_handoff:g}",
                       args.imitate_steps, args.imitate_rounds, args.imitate_epochs, args.imitate_noise, seed=args.seed)
        args.imitation_report = {**report.as_dict(), "seconds": round(time.perf_counter() - start, 1)}
        print(json.dumps({"imitation": args.imitation_report}))
        if args.init_log_std is not None:
            with torch.no_grad():
                model.policy.log_std.fill_(args.init_log_std)
        # The clone before PPO, as the checkpoint of step 0: the arena scores it as any checkpoint.
        (args.out / "checkpoints").mkdir(exist_ok=True)
        model.save(args.out / "checkpoints" / "ppo_0_steps.zip")
        if isinstance(venv, VecNormalize):
            venv.save(str(args.out / "checkpoints" / "ppo_vecnormalize_0_steps.pkl"))
    every = max(args.checkpoint_every // venv.num_envs, 1)
    checkpoint = CheckpointCallback(every, str(args.out / "checkpoints"), name_prefix="ppo", save_vecnormalize=args.normalize)
    callbacks: list[Any] = [checkpoint, TeamMetricsCallback()]
    if not args.no_progress_bar:
        callbacks.append(AgentStepProgressBar())
    # Written before learning too, so checkpoints of an interrupted run can still be evaluated.
    (args.out / "model.json").write_text(json.dumps(metadata(args, model, 0.0), indent=2))
    start = time.perf_counter()
    if args.timesteps > 0:
        model.learn(args.timesteps, callback=CallbackList(callbacks), tb_log_name="ppo")
    seconds = time.perf_counter() - start
    model.save(args.out / "model.zip")
    if isinstance(venv, VecNormalize):
        venv.save(str(args.out / VECNORMALIZE_FILE))
    meta = metadata(args, model, seconds)
    (args.out / "model.json").write_text(json.dumps(meta, indent=2))
    venv.close()
    rate = round(meta["timesteps"] / seconds, 1)
    print(json.dumps({"out": str(args.out), "timesteps": meta["timesteps"], "agent_steps_per_s": rate}))


if __name__ == "__main__":
    main()
