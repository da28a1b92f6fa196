"""A batched env split across worker processes: ``vector_env(n_envs, workers=W)``.

The E envs are cut into W contiguous shards, each an ordinary batched env
(:class:`~coopnav_env.sim.vector_env.VectorCoopNavEnv` or a task's
:class:`~coopnav_env.tasks.task_vector_env.VectorCoopNavTaskEnv`): shard 0 runs in the
calling process, which would otherwise wait idle while the others step, and shard w >= 1 in
worker process w, so every stage (filters, lasers, fusion bookkeeping, pymunk) runs on W
cores at once, Python included, which numba's threads cannot do. Shard w is built with
``first_env_index`` = its first global env, so env k is seeded from ``env_seed(seed, k)``
whatever W is: the outputs are those of the one-process batch bit for bit, for any worker
count (tested).

What crosses the process boundary per step: the validated actions down, the shard's step
result (arrays) up, through one pipe per worker; the caller's own shard needs neither. With
W processes for W shards (not W + 1), two processes of a 2-core machine wake each other twice a
step instead of four times: in a virtual machine each wake-up costs tens to hundreds of
microseconds (E = 64 on 2 cores: +4 % at the default config, +6 % at 256 particles against a
caller that only waited), and each side polls its pipe for up to :data:`WAIT_SPIN_S` before it
sleeps, which saves most of the rest. Actions are checked in the caller's process first (shape, NaN, clipping with its one
warning), so errors name the global env index and the warning is raised where the caller can catch
it. Every shard runs its numba kernels on one thread (the caller's shard too, while it steps): the
processes are the parallelism.

Rendering needs ``workers=1`` (the rendered env's state lives in a worker).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import time
import traceback
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

import gymnasium
import numpy as np

from coopnav_env.sim.engine import check_batch_range, parse_batch_actions

StepResult = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]
ShardFactory = Callable[..., Any]
"""``factory(n_envs, first_env_index=k, **kwargs)`` -> a batched env (the vector API)."""

_SHARED_ATTRIBUTES = ("n_agents", "possible_agents", "single_observation_space", "single_action_space",
                      "single_state_space", "observation_layout", "metadata", "team", "action_mode", "max_cycles",
                      "clips_actions")


class WorkerError(RuntimeError):
    """A worker's traceback: the cause of the exception re-raised in the caller (or the error itself if it could not be sent)."""


def _report(connection: Connection, error: Exception) -> None:
    """Send ``error`` and its traceback to the caller (as text alone if the exception does not pickle)."""
    text = traceback.format_exc()
    try:
        connection.send(("error", (error, text)))
    except Exception:  # an exception that does not pickle: its type and message as text
        connection.send(("error", (WorkerError(f"{type(error).__name__}: {error}"), text)))


def shard_sizes(n_envs: int, workers: int) -> list[int]:
    """Envs per worker: contiguous and as even as possible (the first ``n_envs % workers`` get one more)."""
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if workers > n_envs:
        raise ValueError(f"workers={workers} exceeds n_envs={n_envs}: every worker needs at least one env")
    base, extra = divmod(n_envs, workers)
    return [base + (w < extra) for w in range(workers)]


def _run(shard: Any, command: str, argument: Any) -> Any:
    """A shard's answer to a worker command (``step``, ``reset``, ``getattr``)."""
    if command == "step":
        return shard.step(argument)
    if command == "reset":
        return shard.reset(**argument)
    if command == "getattr":
        return getattr(shard, argument)
    raise ValueError(f"unknown worker command {command!r}")


WAIT_SPIN_S = 0.002
"""How long [s] a process polls its pipe before it sleeps in ``recv`` (the caller for a worker's result, a worker
for its next command). Read when the env is built, workers included; 0: sleep at once.

In a virtual machine a sleeping process's wake-up costs tens to hundreds of microseconds, twice a step; the
other side usually answers within a millisecond. On 2 cores: +4 % env-steps/s at E = 64 and 256 particles,
+5.5 % at E = 16, nothing measurable at the default config (docs/benchmarks.md, round 13). The poll burns its
core meanwhile, which on a machine with a process per core would otherwise idle."""


def _receive(connection: Connection, spin_s: float) -> Any:
    """``connection.recv()``, after polling for up to ``spin_s`` [s] (see :data:`WAIT_SPIN_S`)."""
    if spin_s > 0 and not connection.poll():
        deadline = time.perf_counter() + spin_s
        while not connection.poll() and time.perf_counter() < deadline:
            pass
    return connection.recv()


def numba_threads(count: int) -> int:
    """Set numba's thread count for the calling thread (a thread-local setting) to ``count``; returns the previous one."""
    import numba

    before = numba.get_num_threads()
    if count != before:
        numba.set_num_threads(count)
    return before


def _serve(connection: Connection, factory: ShardFactory, n_envs: int, first_env_index: int, kwargs: dict[str, Any],
           spin_s: float = 0.0) -> None:
    """A worker's loop: build the shard, then answer (command, argument) messages until ``close``.

    ``spin_s``: the caller's :data:`WAIT_SPIN_S` (polling before each wait for a command).
    """
    numba_threads(1)  # the workers are the parallelism; threads would only contend for the cores
    try:
        shard = factory(n_envs, first_env_index=first_env_index, **kwargs)
        connection.send(("ok", None))  # built (the caller reads the shared attributes from its own shard)
    except Exception as error:  # reported to the caller, who raises it
        _report(connection, error)
        return
    while True:
        command, argument = _receive(connection, spin_s)
        try:
            if command == "close":
                shard.close()
                connection.send(("ok", None))
                return
            connection.send(("ok", _run(shard, command, argument)))
        except Exception as error:  # reported to the caller, who raises it; the worker serves on
            _report(connection, error)


def _concatenate_infos(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """The shards' info dicts as one: every array joined along the env axis, nested dicts likewise."""
    joined: dict[str, Any] = {}
    for key, first in parts[0].items():
        values = [part[key] for part in parts]
        joined[key] = _concatenate_infos(values) if isinstance(first, dict) else np.concatenate(values, axis=0)
    return joined


def _with_final_keys(observations: np.ndarray, infos: dict[str, Any]) -> dict[str, Any]:
    """A shard's infos with ``final_observation`` / ``final_info`` present (its current step where none ended)."""
    if "final_observation" in infos:
        return infos
    current = {key: value for key, value in infos.items() if key != "_final"}
    return {**current, "final_observation": observations, "final_info": current, "_final": infos["_final"]}


def merge_steps(parts: list[StepResult]) -> StepResult:
    """The shards' step results as the whole batch's, in shard order.

    Where some shards had envs that ended and others not, the others' rows of ``final_observation`` and
    ``final_info`` are their current step, as the one-process batch fills them.
    """
    observations = np.concatenate([part[0] for part in parts], axis=0)
    rewards, terminations, truncations = (np.concatenate([part[i] for part in parts], axis=0) for i in (1, 2, 3))
    infos = [part[4] for part in parts]
    if any("final_observation" in part_infos for part_infos in infos):
        infos = [_with_final_keys(part[0], part_infos) for part, part_infos in zip(parts, infos, strict=True)]
    return observations, rewards, terminations, truncations, _concatenate_infos(infos)


def vector_env_of(factory: ShardFactory, n_envs: int, workers: int = 1, **kwargs: Any) -> Any:
    """``factory(n_envs, **kwargs)`` in this process (``workers`` 1), else a :class:`ShardedVectorEnv` of W of its shards."""
    if workers != 1:
        return ShardedVectorEnv(factory, n_envs, workers, **kwargs)
    return factory(n_envs, **kwargs)


class ShardedVectorEnv:
    """E envs of a batched env class in W worker processes (see the module docstring).

    Args:
        factory: builds one shard, ``factory(n, first_env_index=k, **kwargs)`` (a class or a picklable function).
        n_envs: E, the total number of envs.
        workers: W >= 2 processes (``shard_sizes`` splits the envs).
        **kwargs: passed to every shard's factory (the env's or the task's configuration).

    The vector API of the shard class: ``reset``, ``step``, ``close``, ``n_envs``, ``n_agents``,
    ``possible_agents``, ``single_observation_space``, ``single_action_space``,
    ``observation_space``, ``action_space``, and the task's ``team``, ``action_mode`` and
    ``max_cycles`` where the shards have them. ``workers`` and ``shard_sizes`` say how it is split.
    """

    render_mode: str | None = None
    render_env = 0

    def __init__(self, factory: ShardFactory, n_envs: int, workers: int, **kwargs: Any) -> None:
        check_batch_range(n_envs)
        if kwargs.get("render_mode") is not None:
            raise ValueError("rendering needs workers=1: the rendered env would live in a worker process")
        self.shard_sizes = shard_sizes(n_envs, workers)
        self.workers = workers
        self.n_envs = n_envs
        context = multiprocessing.get_context("spawn")  # fork would copy numba's OpenMP state into the child
        self._bounds = np.cumsum([0, *self.shard_sizes])
        self._spin_s = WAIT_SPIN_S
        # Indexed by shard: shard 0 (the caller's) has no pipe and no process.
        self._connections: list[Connection | None] = [None]
        self._processes: list[Any] = [None]
        for w in range(1, workers):
            parent, child = context.Pipe()
            process = context.Process(target=_serve, args=(child, factory, self.shard_sizes[w], int(self._bounds[w]),
                                                           kwargs, self._spin_s), daemon=True)  # fmt: skip
            process.start()
            child.close()
            self._connections.append(parent)
            self._processes.append(process)
        self._closed = False
        try:
            self._local = factory(self.shard_sizes[0], first_env_index=0, **kwargs)
        except Exception:
            with contextlib.suppress(Exception):  # the workers' replies; their own errors give way to the caller's
                self._gather()
            self.close()
            raise
        self._gather()
        shared: dict[str, Any] = {name: getattr(self._local, name, None) for name in _SHARED_ATTRIBUTES}
        self.n_agents: int = shared["n_agents"]
        self.possible_agents: list[str] = list(shared["possible_agents"])
        self.single_observation_space: gymnasium.spaces.Box = shared["single_observation_space"]
        self.single_action_space: gymnasium.spaces.Box = shared["single_action_space"]
        self.single_state_space: gymnasium.spaces.Box | None = shared["single_state_space"]  # a task's (critics only)
        self.observation_layout = shared["observation_layout"]
        self.metadata: dict[str, Any] = {**shared["metadata"], "workers": workers}
        self.team = shared["team"]
        self.action_mode: str | None = shared["action_mode"]
        self.max_cycles = shared["max_cycles"]
        self._clips_actions = bool(shared["clips_actions"])
        shape = (n_envs, self.n_agents)
        low, high = self.single_observation_space.low, self.single_observation_space.high
        self.observation_space = gymnasium.spaces.Box(
            np.broadcast_to(low, (*shape, low.size)), np.broadcast_to(high, (*shape, high.size)), dtype=np.float32)
        action = self.single_action_space
        self.action_space = gymnasium.spaces.Box(
            np.broadcast_to(action.low, (*shape, action.low.size)), np.broadcast_to(action.high, (*shape, action.high.size)),
            dtype=np.float32)
        self._started = False
        self._warned_clip = False

    def _gather(self) -> list[Any]:
        """Every worker's reply, in shard order (from shard 1); the first worker's exception is re-raised here.

        The exception keeps its type (a bad configuration is the ``ConfigError`` it is with one process);
        its cause is a :class:`WorkerError` with the worker's index and traceback.
        """
        replies: list[Any] = []
        failure: tuple[int, BaseException, str] | None = None
        for w, connection in enumerate(self._connections):
            if connection is None:  # the caller's shard
                continue
            try:
                status, reply = _receive(connection, self._spin_s)  # every worker answers: the pipes stay in step
            except EOFError:  # the worker process is gone (killed, out of memory, a crash in compiled code)
                raise self._died(w) from None
            if status == "error" and failure is None:
                failure = (w, reply[0], reply[1])
            replies.append(reply)
        if failure is not None:
            w, error, text = failure
            raise error from WorkerError(f"worker {w} (envs {self._bounds[w]}-{self._bounds[w + 1] - 1}):\n{text}")
        return replies

    def _died(self, w: int) -> WorkerError:
        """The error for worker ``w``'s death, after closing the env (the other workers are stopped)."""
        self._processes[w].join(timeout=1)
        self.close()
        return WorkerError(f"worker {w} (envs {self._bounds[w]}-{self._bounds[w + 1] - 1}) died "
                           f"(exit code {self._processes[w].exitcode}); the sharded env is closed")

    def _broadcast(self, command: str, arguments: list[Any]) -> list[Any]:
        """``command`` with ``arguments[w]`` on every shard: the workers' sent first, then the caller's run here."""
        if self._closed:
            raise RuntimeError("the sharded env is closed")
        for w, (connection, argument) in enumerate(zip(self._connections, arguments, strict=True)):
            if connection is None:
                continue
            try:
                connection.send((command, argument))
            except (BrokenPipeError, ConnectionResetError):
                raise self._died(w) from None
        threads = numba_threads(1)
        try:
            mine = _run(self._local, command, arguments[0])
        except Exception:
            self._gather()  # every worker answers first, so the pipes stay in step
            raise
        finally:
            numba_threads(threads)
        return [mine, *self._gather()]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a new episode in every env; env k from ``env_seed(seed, k)`` as in the one-process batch."""
        replies = self._broadcast("reset", [{"seed": seed, "options": options}] * self.workers)
        self._started = True
        return np.concatenate([r[0] for r in replies], axis=0), _concatenate_infos([r[1] for r in replies])

    def step(self, actions: Any) -> StepResult:
        """One step of every env with ``actions (E, N, A)``, validated here, stepped in the workers."""
        if not self._started:
            raise RuntimeError("step() before reset(); call reset() first")
        parsed, self._warned_clip = parse_batch_actions(
            actions, self.n_envs, self.possible_agents, self.single_action_space.shape[0], self._clips_actions,
            self._warned_clip, stacklevel=3)
        bounds = self._bounds
        return merge_steps(self._broadcast("step", [parsed[bounds[w]:bounds[w + 1]] for w in range(self.workers)]))

    def get_shard_attribute(self, name: str) -> list[Any]:
        """Attribute ``name`` of every shard, in shard order (e.g. ``"env_seeds"``, ``"episode_seeds"``)."""
        return self._broadcast("getattr", [name] * self.workers)

    def render(self) -> None:
        """Sharded envs do not render (``None``): build the env with ``workers=1`` for frames."""
        gymnasium.logger.warn("a sharded vector env does not render; use workers=1")

    def close(self) -> None:
        """Stop the workers (idempotent)."""
        if self._closed:
            return
        self._closed = True
        local = self.__dict__.get("_local")
        if local is not None:
            local.close()
        for connection in self._connections:
            if connection is None:
                continue
            try:
                connection.send(("close", None))
                # A reply still pending (a step whose broadcast failed at another worker) comes first.
                while connection.poll(10) and connection.recv()[1] is not None:
                    pass
            except (BrokenPipeError, EOFError, OSError):
                pass
            connection.close()
        for process in self._processes:
            if process is None:
                continue
            process.join(timeout=10)
            if process.is_alive():
                process.terminate()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # at interpreter shutdown there is nobody left to tell
            self.close()
