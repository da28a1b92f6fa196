"""The simulation engine of E envs: worlds, sensors, filters and rewards as arrays.

One :class:`BatchEngine` holds E envs of one configuration. A step drives every
env's robots (one :class:`~coopnav_env.sim.world.BatchWorld`), casts every
laser ray and line of sight in one kernel call
(:class:`~coopnav_env.sim.sensors.BatchLaserScanner`,
:func:`~coopnav_env.sim.sensors.detect_batch`), runs each env's particle filters
and returns rewards, observations and infos as ``(E, N, ...)`` arrays.

Env e draws every random number from its own generator ``rngs[e]``, in the order
a single env draws them, so env e of a batch equals a batch of one with that
generator bit for bit. Robot k's actuation (its per-episode biases and per-step
speed and steering noise) comes from ``motion_rngs[e][k]``, the k-th stream
spawned from ``rngs[e]`` at reset: robot k drives with the same noise in a team
of any size, so a lone robot and a team's robot 0 on the same seed share their
dead-reckoning errors (common random numbers for paired comparisons).
:class:`~coopnav_env.sim.env.CoopNavEnv` is the batch of one;
:class:`~coopnav_env.sim.vector_env.VectorCoopNavEnv` adds autoreset.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopnav_env.backend import NUMBA_AVAILABLE
from coopnav_env.config import EnvConfig
from coopnav_env.filter.anchor_session import version_beliefs
from coopnav_env.filter.filter_bank import FilterBank, Rounds
from coopnav_env.filter.kinematics import BicycleModel, FloatArray, wrap_angle
from coopnav_env.filter.localization import CooperativeLocalizer, PendingUpdate
from coopnav_env.filter.measurements import BEACON, Detections
from coopnav_env.filter.recovery import InnovationMonitor, beacon_innovations
from coopnav_env.sim.metrics_kernel import fill_metrics
from coopnav_env.sim.observation import Float32Array, ObservationLayout, build_observations
from coopnav_env.sim.sensors import BatchDetections, BatchLaserScanner, LaserScanner, _draw_normals, detect, detect_batch
from coopnav_env.sim.world import BatchWorld, World, default_start_poses, same_but_obstacles

BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

# Every key of each agent's info dict (documented in docs/env.md, checked by tests/test_docs.py).
INFO_KEYS = (
    "true_pose", "estimate", "covariance", "position_error", "heading_error", "nees", "ess", "sees_beacon",
    "seen_by_beacon", "sees_teammates", "beacon_terms", "teammate_terms", "injected", "collisions",
)
_ARRAY_KEYS = ("true_pose", "estimate", "covariance")
assert INFO_KEYS[: len(_ARRAY_KEYS)] == _ARRAY_KEYS  # per_agent_infos builds each info in INFO_KEYS order
_NEES_JITTER = 1e-9 * np.eye(3)  # keeps a collapsed cloud's covariance invertible in the NEES


def reject_non_finite(parsed: FloatArray, agents: Sequence[str]) -> None:
    """Raise a ``ValueError`` naming the first agent (and env, for batches) whose action ``(..., N, A)`` has a NaN or inf."""
    if not np.isfinite(parsed).all():  # then find the first bad action, to name it
        where = np.argwhere(~np.isfinite(parsed).all(axis=-1))[0]
        env = f"env {int(where[0])}: " if len(where) > 1 else ""
        raise ValueError(f"{env}action of {agents[int(where[-1])]} is not finite: {parsed[tuple(where)].tolist()}")


def check_actions(parsed: FloatArray, agents: Sequence[str], warned: bool, stacklevel: int = 4) -> tuple[FloatArray, bool]:
    """Reject non-finite actions ``(..., N, 2)`` (naming the agent) and clip to [-1, 1], warning once.

    Returns:
        the clipped actions and whether the warning has been given (pass it back next time).

    Raises:
        ValueError: for a NaN or infinite entry.
    """
    reject_non_finite(parsed, agents)
    if np.abs(parsed).max(initial=0.0) > 1.0:
        if not warned:
            warnings.warn("actions outside [-1, 1] are clipped (warned once per env)", stacklevel=stacklevel)
            warned = True
        parsed = parsed.clip(-1.0, 1.0)
    return parsed, warned


def check_batch_range(n_envs: Any, first_env_index: Any = 0) -> None:
    """Raise a ``ValueError`` unless ``n_envs`` is an int >= 1 and ``first_env_index`` an int >= 0 (a batch's envs)."""
    if not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be an int >= 1, got {n_envs!r}")
    if not isinstance(first_env_index, int) or first_env_index < 0:
        raise ValueError(f"first_env_index must be an int >= 0, got {first_env_index!r}")


def parse_batch_actions(actions: Any, n_envs: int, agents: Sequence[str], action_size: int, clip: bool, warned: bool,
                        stacklevel: int = 4) -> tuple[FloatArray, bool]:
    """Batched actions as a float64 ``(E, N, action_size)`` array, checked.

    Args:
        clip: clip to [-1, 1] with one warning (the plain env's and the direct mode's actions); else only
            reject non-finite entries (a guided task's commands).
        warned: whether the clipping warning was given already (pass the returned flag back).

    Raises:
        ValueError: for a wrong shape, or a NaN or infinite entry (naming the env and the agent).
    """
    parsed = np.asarray(actions, dtype=np.float64)
    expected = (n_envs, len(agents), action_size)
    if parsed.shape != expected:
        raise ValueError(f"actions must have shape (n_envs, n_agents, action size) = {expected}, got {parsed.shape}")
    if clip:
        return check_actions(parsed, agents, warned, stacklevel=stacklevel + 1)
    reject_non_finite(parsed, agents)
    return parsed, warned


def per_agent_infos(arrays: dict[str, np.ndarray], e: int, agents: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Env ``e``'s infos as PettingZoo's dict per agent (``sees_teammates`` as agent names)."""
    scalars = {key: arrays[key][e].tolist() for key in INFO_KEYS if key not in _ARRAY_KEYS}
    rows = [arrays[key][e] for key in _ARRAY_KEYS]
    infos = {}
    for i, agent in enumerate(agents):
        # The array keys lead INFO_KEYS and the scalars follow in its order: the documented key order.
        info: dict[str, Any] = {key: row[i] for key, row in zip(_ARRAY_KEYS, rows)}
        for key, values in scalars.items():
            info[key] = values[i]
        info["sees_teammates"] = [a for a, seen in zip(agents, scalars["sees_teammates"][i]) if seen]
        infos[agent] = info
    return infos


class BatchEngine:
    """E envs of one configuration, stepped together.

    Args:
        config: the configuration every env shares.
        n_envs: E.

    Each env must be started with :meth:`reset_env` before the first :meth:`step`.
    State (``(E, N, ...)`` unless noted): ``poses`` (ground truth), ``scan``, ``detections``,
    ``estimates``, ``covariances``, ``ess``, ``last_actions``, ``collisions``, ``num_cycles (E,)``.
    """

    def __init__(self, config: EnvConfig, n_envs: int) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        self.config = config
        self.n_envs = n_envs
        n, k = config.n_robots, config.n_robots + 1
        self.layout = ObservationLayout.for_config(config)
        self.motion_model = BicycleModel(config.robot.wheelbase_m)
        self.rngs: list[np.random.Generator] = [np.random.default_rng(0)] * n_envs  # replaced by reset_env
        self.motion_rngs: list[list[np.random.Generator]] = [[]] * n_envs  # robot k's actuation stream, per env
        self.worlds: list[World] = []
        self.localizers: list[CooperativeLocalizer] = []
        self._started = np.zeros(n_envs, dtype=bool)
        self.speed_scale = np.ones((n_envs, n))
        self.steering_offset = np.zeros((n_envs, n))
        self.last_actions = np.zeros((n_envs, n, 2))
        self.collisions: IntArray = np.zeros((n_envs, n), dtype=np.int64)
        self.num_cycles: IntArray = np.zeros(n_envs, dtype=np.int64)
        self.poses = np.zeros((n_envs, n, 3))
        self.scan = np.zeros((n_envs, n, config.sensors.n_rays))
        self.detections = BatchDetections(np.zeros((n_envs, k, k), dtype=bool), np.zeros((n_envs, k, k)),
                                          np.zeros((n_envs, k, k)))
        self.estimates = np.zeros((n_envs, n, 3))
        self.covariances = np.zeros((n_envs, n, 3, 3))
        self.ess = np.zeros((n_envs, n))  # effective sample size (not / M)
        self.position_error = np.zeros((n_envs, n))  # |estimate - true| [m] (ground truth: rewards and infos)
        self.terms_used: IntArray = np.zeros((n_envs, n, 2), dtype=np.int64)
        self.updated: BoolArray = np.zeros((n_envs, n), dtype=bool)
        self.injected: IntArray = np.zeros((n_envs, n), dtype=np.int64)
        self.bank = FilterBank(n_envs, n, config.filter.n_particles)
        """Every env's particles in one array: predict and estimate are one kernel call each."""
        self.innovations = InnovationMonitor(n_envs * n, config.filter.injection_innovation_alpha,
                                             config.filter.injection_innovation_steps)  # fmt: skip
        """Every env's recovery counts (its localizer's monitor keeps a view): one innovation test for all envs."""
        # Every env's belief versions, as views its localizer's anchor sessions keep: one call versions them all.
        self._belief_versions = (np.zeros((n_envs, n), dtype=np.int64), np.ones((n_envs, n), dtype=bool),
                                 np.zeros((n_envs, n), dtype=np.int64))  # fmt: skip
        self._batch: BatchWorld | None = None
        self._laser: BatchLaserScanner | None = None
        self._restarted: list[int] = []  # envs with a new world since the batch was built
        self._scales = np.array([config.robot.max_speed_mps, config.robot.max_steering_rad])

    # -- episodes -------------------------------------------------------------
    def reset_env(self, e: int, rng: np.random.Generator, config: EnvConfig | None = None) -> None:
        """Start a new episode in env ``e``; every draw of it comes from ``rng`` (kept as ``rngs[e]``).

        ``config``: this episode's config, the engine's but for ``world.obstacles`` (a task's
        layout drawn from the episode seed); default the engine's.

        Raises:
            ValueError: when ``config`` differs from the engine's in more than the obstacles.
        """
        if config is None:
            config = self.config
        elif not same_but_obstacles(config, self.config):
            raise ValueError("an env's config may differ from the engine's in world.obstacles only")
        start_poses = default_start_poses(config)
        world = World(config, start_poses, rng)
        robot = config.robot
        motion_rngs = rng.spawn(config.n_robots)
        biases = np.array([stream.standard_normal(2) for stream in motion_rngs])  # (N, 2): speed, steering
        self.speed_scale[e] = 1.0 + robot.speed_bias_std_frac * biases[:, 0]
        self.steering_offset[e] = robot.steering_bias_std_rad * biases[:, 1]
        localizer = CooperativeLocalizer(
            config.filter,
            world.beacon_xy,
            config.n_robots,
            self.motion_model,
            rng,
            outlier_range_max_m=max(config.sensors.range_max_m, config.beacon.range_m),
            backend=config.backend,
        )
        for index, (rule, propagator) in enumerate(config.fusion_roles or ()):
            localizer.set_fusion_rule(index, rule, propagator)
        localizer.reset(start_poses)
        localizer.innovations.adopt(self.innovations.failures[e * config.n_robots : (e + 1) * config.n_robots])
        localizer.stationary.adopt(*(array[e] for array in self._belief_versions))
        if len(self.worlds) < self.n_envs:  # the first start fills the slots in order
            if e != len(self.worlds):
                raise ValueError(f"start envs in order: env {len(self.worlds)} before env {e}")
            self.worlds.append(world)
            self.localizers.append(localizer)
        else:
            self.worlds[e], self.localizers[e] = world, localizer
        self.rngs[e] = rng
        self.motion_rngs[e] = motion_rngs
        self._started[e] = True
        self._restarted.append(e)  # new obstacles: swapped into the batch (once) at the next step
        self.last_actions[e] = 0.0
        self.collisions[e] = 0
        self.num_cycles[e] = 0
        self.terms_used[e] = 0
        self.updated[e] = False
        # The first sensing of an episode, as a single env does it (its own world, its own draws).
        poses = world.robot_poses()
        self.poses[e] = poses
        self.scan[e] = LaserScanner(config, world).scan(poses, rng)
        sensed = detect(config, world, poses, rng)
        self.detections.visible[e], self.detections.ranges[e] = sensed.visible, sensed.ranges
        self.detections.bearings[e] = sensed.bearings
        self._read_filter(e)
        self.position_error[e] = np.linalg.norm(self.estimates[e, :, :2] - poses[:, :2], axis=-1)

    def _world_batch(self) -> tuple[BatchWorld, BatchLaserScanner]:
        restarted, self._restarted = self._restarted, []
        if self.n_envs == 1:
            if restarted or self._batch is None or self._laser is None:  # a single world is its own batch
                self._batch = self.worlds[0].batch
                self._laser = BatchLaserScanner(self.config, self._batch)
            return self._batch, self._laser
        if self._batch is None or self._laser is None:
            if not self._started.all():
                raise RuntimeError(f"envs {np.flatnonzero(~self._started).tolist()} were never reset")
            self._batch = BatchWorld(self.worlds)
            self._laser = BatchLaserScanner(self.config, self._batch)
        elif restarted:  # the laser rebuilds its geometry when the batch's version changes
            self._batch.replace_many(restarted, [self.worlds[e] for e in restarted])
        return self._batch, self._laser

    def _read_filter(self, e: int) -> None:
        localizer = self.localizers[e]
        self.estimates[e] = localizer.estimates
        self.covariances[e] = localizer.covariances
        self.ess[e] = localizer.filter.effective_sample_size()
        self.terms_used[e] = localizer.terms_used
        self.updated[e] = localizer.updated
        self.injected[e] = localizer.injected

    # -- stepping -------------------------------------------------------------
    def step(self, actions: FloatArray) -> FloatArray:
        """Advance every env one step with normalized ``actions (E, N, 2)`` in [-1, 1] (already checked).

        Returns:
            rewards ``(E, N)``: ``-error_reward_weight * position error - collision_penalty * new collisions``.
        """
        config = self.config
        robot = config.robot
        batch, laser = self._world_batch()
        commands = actions * self._scales
        streams = [stream for robots in self.motion_rngs for stream in robots]  # env by env, robot by robot
        noise = _draw_normals(streams, (2,)).reshape(self.n_envs, config.n_robots, 2)
        true_speed = commands[..., 0] * (self.speed_scale + robot.speed_noise_frac * noise[..., 0])
        true_steering = (commands[..., 1] + self.steering_offset + robot.steering_noise_std_rad * noise[..., 1]).clip(
            -robot.max_steering_rad,
            robot.max_steering_rad,
        )
        batch.advance(true_speed, true_steering, config.dt_s)
        poses = batch.robot_poses()
        self.poses = poses
        self.scan = laser.scan(poses, self.rngs)
        self.detections = detect_batch(config, batch, poses, self.rngs)
        self._filter_step(commands)
        self.last_actions = np.array(actions, dtype=np.float64)
        self.num_cycles += 1
        collisions = batch.collisions()
        new_collisions = collisions - self.collisions
        self.collisions = collisions
        offset = self.estimates[..., :2] - poses[..., :2]
        # np.linalg.norm's own arithmetic for a 2-vector (sqrt of the sum of squares), without its ~10 us of checks.
        self.position_error = np.sqrt(offset[..., 0] * offset[..., 0] + offset[..., 1] * offset[..., 1])
        return -config.error_reward_weight * self.position_error - config.collision_penalty * new_collisions

    def _filter_step(self, commands: FloatArray) -> None:
        """Every env's localizer step (:meth:`CooperativeLocalizer.step`'s phases), each stage batched over all E*N filters.

        Term selection stays per env; predict, each intersection round, the multiplied terms' likelihood,
        update, resample and roughen, and estimate are one kernel call each for the whole bank.
        """
        config, localizers, bank = self.config, self.localizers, self.bank
        n = config.n_robots
        filters = [loc.filter for loc in localizers]
        controls = commands.reshape(-1, 2)
        first = localizers[0]
        bank.predict(filters, self.motion_model, controls, first.control_std(controls), config.dt_s, first.steering_limit)
        # Intersection batched across envs (one call per round and stage), then each env's sessions, as in its own order.
        defer = bank.can_batch(filters)
        pendings = [loc.prepare_update(commands[e], config.dt_s, self.detections.env(e), predicted=True,
                                       defer_intersection=defer) for e, loc in enumerate(localizers)]  # fmt: skip
        if defer:
            deferred = [(e, loc, p) for e, (loc, p) in enumerate(zip(localizers, pendings, strict=True)) if p is not None]
            rounds: list[Rounds] = [[] for _ in localizers]
            for e, loc, p in deferred:
                if p.intersected is not None and len(p.intersected.robots):
                    rounds[e] = loc.intersection_rounds(p.intersected, commands[e], config.dt_s)
            team = np.arange(n)
            widened = [e for e, each in enumerate(rounds) if each and localizers[e].has_sessions(team)]
            before = {e: bank.particles[e * n : (e + 1) * n].copy() for e in widened}
            bank.intersect(filters, first.measurement_model, rounds)
            for e, start in before.items():  # the sessions follow the particles that the widening moved
                localizers[e].follow_moves(team, start)
            for e, loc, p in deferred:
                if p.in_session is not None and len(p.in_session.robots):
                    p.sessions = loc.session_log_likelihood(p.in_session, commands[e], config.dt_s)
        updated_weights = None  # this step's weights after its update (None: no update, or the per-env path)
        injected_now = False  # whether a recovery injection replaced particles after the update
        if any(p is not None for p in pendings):
            if any(p is not None and p.belief is not None for p in pendings) or not bank.can_batch(filters):
                total = np.zeros(bank.log_weights.shape)
                for e, (loc, pending) in enumerate(zip(localizers, pendings, strict=True)):
                    if pending is not None:
                        total[e * n : (e + 1) * n] = loc.product_log_likelihood(pending)
            else:
                uncertain = config.filter.teammate_uncertainty
                total = bank.product_log_likelihood(filters, first.measurement_model, pendings, uncertain)
            mask = np.zeros(len(total), dtype=bool)
            for e, (loc, pending) in enumerate(zip(localizers, pendings, strict=True)):
                if pending is not None:
                    loc.record_update(pending, total[e * n : (e + 1) * n], test_innovations=False)
                    mask[e * n : (e + 1) * n] = pending.mask
            if first.tests_innovations:
                self._test_innovations(pendings, defer)
            sessions = None  # the anchor sessions' increments, exempt from tempering
            if config.filter.tempering_min_ess > 0 and any(p is not None and p.sessions is not None for p in pendings):
                sessions = np.zeros(total.shape)
                for e, pending in enumerate(pendings):
                    if pending is not None and pending.sessions is not None:
                        sessions[e * n : (e + 1) * n] = pending.sessions
            # The roughened particles' old positions are kept only for sessions to follow (none open: no copy).
            follow = config.filter.session_follows_moves and any(loc.stationary.sessions.sessions for loc in localizers)
            followed = bank.update_and_resample(filters, total, mask, config.filter.resample_threshold,
                                                config.filter.roughening_scale, first.roughening_min_std,
                                                keep_roughened=follow, untempered=sessions)  # fmt: skip
            updated_weights = bank.weights_after_update
            exponents = bank.exponents if bank.exponents is not None else np.ones(len(total))
            for e, (loc, pending) in enumerate(zip(localizers, pendings, strict=True)):
                if pending is not None:
                    loc.record_links(pending, exponents[e * n : (e + 1) * n])
            for loc, resampling in zip(localizers, followed, strict=True):
                if resampling is not None:
                    loc.follow_resampling(*resampling)
            if bank.roughened is not None:
                self._follow_roughening(*bank.roughened)
            if config.filter.injection:
                may_inject: Sequence[int] = range(len(localizers))
                if first.tests_innovations:  # only a robot whose sightings failed enough times in a row is injected
                    may_inject = np.flatnonzero(self.innovations.lost().reshape(-1, n).any(axis=1)).tolist()
                for e in may_inject:
                    if (pending := pendings[e]) is not None:
                        injected_now = localizers[e].inject(self.detections.env(e), pending.mask) > 0 or injected_now
        self.updated = np.array([loc.updated for loc in localizers])
        self.injected = np.array([loc.injected for loc in localizers])
        version_beliefs(*self._belief_versions, commands[..., 0], self.updated, self.injected)
        for e, loc in enumerate(localizers):
            loc.finish_step(commands[e], versioned=True)
        # An injection reweights after the update; in a step without one the update's weights and ESS still hold.
        known = None if injected_now else updated_weights
        mean, covariance, ess = bank.estimate(filters, config.filter.estimate_min_weight, known)
        for e, localizer in enumerate(localizers):
            rows = slice(e * n, (e + 1) * n)
            localizer.estimates, localizer.covariances = mean[rows], covariance[rows]
            self.terms_used[e] = localizer.terms_used
        self.estimates = mean.reshape(self.estimates.shape)
        self.covariances = covariance.reshape(self.covariances.shape)
        self.ess = ess.reshape(self.ess.shape)

    def _test_innovations(self, pendings: Sequence[PendingUpdate | None], in_bank: bool) -> None:
        """Every env's recovery test of its beacon sightings (:meth:`CooperativeLocalizer.innovation_terms`) in one call.

        ``in_bank``: the filters' arrays are the bank's views already (else they are synced first).
        """
        n, localizers = self.config.n_robots, self.localizers
        tested = [(e, terms) for e, pending in enumerate(pendings)
                  if pending is not None and (terms := localizers[e].innovation_terms(pending)) is not None]  # fmt: skip
        if not tested:
            return
        if not in_bank:
            self.bank.sync([loc.filter for loc in localizers])
        filter_config = localizers[0].config
        nis, dof = beacon_innovations(
            self.bank.particles, self.bank.log_weights, localizers[0].beacon_pose,  # every env's (same_but_obstacles)
            np.concatenate([terms.robots + e * n for e, terms in tested]),
            np.concatenate([terms.robot_observes for _, terms in tested]),
            np.concatenate([terms.ranges for _, terms in tested]),
            np.concatenate([terms.bearings for _, terms in tested]),
            filter_config.range_sigma_m, filter_config.bearing_sigma_rad,
        )  # fmt: skip
        self.innovations.observe(nis, dof)

    def _follow_roughening(self, rows: NDArray[np.int64], before: FloatArray) -> None:
        """The anchor sessions of the bank's roughened ``rows (R,)`` follow their particles' jitter from ``before``."""
        n = self.config.n_robots
        for e in np.unique(rows // n).tolist():
            mine = rows // n == e
            own_rows = rows[mine] - e * n
            if self.localizers[e].has_sessions(own_rows):
                self.localizers[e].follow_moves(own_rows, before[mine])

    # -- outputs --------------------------------------------------------------
    def observations(self) -> Float32Array:
        """Observations ``(E, N, D)`` float32 (a new array; sensor readings and beliefs only)."""
        return build_observations(
            self.config, self.layout, self.scan, self.detections, self.estimates, self.covariances,
            self.ess / self.config.filter.n_particles, self.last_actions,
        )  # fmt: skip

    def env_detections(self, e: int) -> Detections:
        """Env ``e``'s current detections (views)."""
        return self.detections.env(e)

    def info_arrays(self) -> dict[str, np.ndarray]:
        """Every info key of :data:`coopnav_env.sim.env.INFO_KEYS` as an ``(E, N, ...)`` array.

        ``sees_teammates`` is ``(E, N, N)`` bool (robot i sees robot j; the diagonal is False).
        ``true_pose`` and the errors are ground truth: for metrics and critics, never for actors.
        """
        poses, estimates, covariances = self.poses, self.estimates, self.covariances
        nees, heading_error = np.empty(poses.shape[:2]), np.empty(poses.shape[:2])
        if NUMBA_AVAILABLE:
            fill_metrics(poses, estimates, np.ascontiguousarray(covariances), _NEES_JITTER[0, 0], nees, heading_error)
        else:  # the reference: NEES = residual' P^-1 residual
            residuals = poses - estimates
            residuals[..., 2] = wrap_angle(residuals[..., 2])
            solved = np.linalg.solve(covariances + _NEES_JITTER, residuals[..., None])[..., 0]
            nees = np.einsum("...i,...i->...", residuals, solved)
            heading_error = np.abs(wrap_angle(estimates[..., 2] - poses[..., 2]))
        visible = self.detections.visible
        # Terms that reweighted the particles: none for a robot the filter did not update (e.g. stopped).
        applied = self.terms_used * self.updated[..., None]
        return {
            "true_pose": poses.copy(),
            "estimate": estimates.copy(),
            "covariance": covariances.copy(),
            "position_error": self.position_error.copy(),
            "heading_error": heading_error,
            "nees": nees,
            "ess": self.ess.copy(),
            "sees_beacon": visible[:, 1:, BEACON].copy(),
            "seen_by_beacon": visible[:, BEACON, 1:].copy(),
            "sees_teammates": visible[:, 1:, 1:].copy(),
            "beacon_terms": applied[..., 0],
            "teammate_terms": applied[..., 1],
            "injected": self.injected.copy(),
            "collisions": self.collisions.copy(),
        }
