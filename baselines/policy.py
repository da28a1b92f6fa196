"""The scripted-policy interface shared by every baseline.

Usage (one episode)::

    policy = make_policy("master_slaves", get_scenario("big_loop"), n_robots=3)
    env = coopnav_env.parallel_env(**policy.env_kwargs(seed))
    observations, _ = env.reset(seed=seed)
    policy.configure(env)      # setup hook: fusion rules per role; call after every reset
    policy.reset(observations)
    while env.agents and not policy.done:
        observations, *_ = env.step(policy.act(observations))

A policy sees only what its robots could know: the scenario (map-free: paths,
beacon position, team layout), static sensor geometry, and each step's
observations (own laser scan, own belief, detections, communicated teammate
estimates). ``act`` never receives ``info``; ``configure`` reads only the
env's config and observation layout and writes fusion rules.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, Protocol

import numpy as np

from coopnav_env.config import EnvConfig
from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.nav.navigation import NavigationGains, PathFollower, estimated_pose
from coopnav_env.nav.paths import Path
from coopnav_env.sim.sensors import laser_ray_angles
from coopnav_env.tasks.scenarios import Scenario

Observations = dict[str, np.ndarray]
Actions = dict[str, np.ndarray]
STOP = np.zeros(2, dtype=np.float32)
HOME_SETTLE_S = 2.0  # a loop ends after the beacon has been in touch this long [s]


class ConfigurableEnv(Protocol):
    """What :meth:`ScriptedPolicy.configure` may touch: config, layout, fusion rules."""

    config: EnvConfig
    possible_agents: list[str]

    @property
    def observation_layout(self) -> Any: ...

    @property
    def localizer(self) -> Any: ...


class ScriptedPolicy(ABC):
    """Base of the scripted baselines: a team layout, fusion rules and a controller.

    Args:
        scenario: world, beacon and reference paths.
        gains: navigation gains for every robot.
    """

    name = "scripted"

    def __init__(self, scenario: Scenario, gains: NavigationGains | None = None) -> None:
        self.scenario = scenario
        self.gains = gains or NavigationGains()
        self.config: EnvConfig | None = None
        self.slices: dict[str, slice] = {}
        self.agents: list[str] = []
        self.followers: dict[str, PathFollower] = {}
        self.last_observations: Observations = {}
        self.finished: set[str] = set()
        self.home_steps: dict[str, int] = {}

    # -- team layout -------------------------------------------------------
    @abstractmethod
    def start_poses(self) -> list[tuple[float, float, float]]:
        """Start pose of each robot [m, rad] (known to the robots: the filters start there)."""

    @abstractmethod
    def reference_paths(self) -> list[Path]:
        """The closed reference path of each robot."""

    @property
    def tracked(self) -> list[int]:
        """Robots whose localization error the strategy is judged on (paper's figures)."""
        return [0]

    @property
    def measure_loop(self) -> int:
        """Which loop the metrics cover (1 = the first; far_loop uses the second, see docs)."""
        return 2 if self.scenario.name == "far_loop" else 1

    def fusion_rules(self) -> list[tuple[str, int | None]]:
        """Fusion rule (and propagator index for ``"scout"``) per robot."""
        return [("beacon_first", None)] * len(self.start_poses())

    def filter_overrides(self) -> dict[str, Any]:
        """Filter config entries the strategy needs (e.g. ``update_only_when_moving``)."""
        return {}

    def time_budget_s(self) -> float:
        """Simulated time after which the experiment gives up [s]."""
        speed = self.gains.speed_frac * 1.0
        return 3.0 * (self.measure_loop + 0.5) * max(p.length for p in self.reference_paths()) / speed

    def env_kwargs(self, seed: int, **overrides: Any) -> dict[str, Any]:
        """``coopnav_env.parallel_env`` kwargs: the scenario with this team."""
        filter_section = {**self.filter_overrides(), **overrides.pop("filter", {})}
        kwargs = self.scenario.env_kwargs(seed, self.start_poses(), filter=filter_section, **overrides)
        kwargs.setdefault("max_cycles", math.ceil(self.time_budget_s() / kwargs.get("dt_s", 0.1)))
        return kwargs

    # -- episode -----------------------------------------------------------
    def configure(self, env: ConfigurableEnv) -> None:
        """Setup hook, after every ``env.reset``: read static config, set each robot's fusion rule."""
        self.config = env.config
        self.slices = dict(env.observation_layout.slices)
        self.agents = list(env.possible_agents)
        for robot, (rule, propagator) in enumerate(self.fusion_rules()):
            env.localizer.set_fusion_rule(robot, rule, propagator)

    def reset(self, observations: Observations) -> None:
        """Start an episode from the first observations."""
        if self.config is None:
            raise RuntimeError("call policy.configure(env) after env.reset() and before policy.reset()")
        config = self.config
        angles = laser_ray_angles(config.sensors)
        self.followers = {}
        self.finished = set()
        self.home_steps = {}
        for agent, path in zip(self.agents, self.reference_paths(), strict=True):
            follower = PathFollower(path, config.robot, angles, config.sensors.range_max_m, self.gains)
            follower.reset(self.pose(observations, agent))
            self.followers[agent] = follower

    def act(self, observations: Observations) -> Actions:
        """Normalized ``[speed, steering]`` per agent from this step's observations only."""
        self.last_observations = observations
        assert self.config is not None
        settle_steps = round(HOME_SETTLE_S / self.config.dt_s)
        for index in self.tracked:  # latched: teammates rarely reach home at the same moment
            agent = self.agents[index]
            if agent in self.followers:  # a waiting robot's progress follows its estimate too (it may correct)
                self.followers[agent].update_progress(self.pose(observations, agent))
            self.home_steps[agent] = self.home_steps.get(agent, 0) + 1 if self.at_home(agent) else 0
            # The filter needs a moment with the beacon to correct a drifted estimate, and with it the progress.
            settled = self.home_steps[agent] >= settle_steps
            if agent in self.followers and self.estimated_loops(agent) >= self.measure_loop and settled:
                self.finished.add(agent)
        return self.decide(observations)

    @abstractmethod
    def decide(self, observations: Observations) -> Actions:
        """The strategy's actions for this step's observations (called by :meth:`act`)."""

    # -- helpers -----------------------------------------------------------
    def pose(self, observations: Observations, agent: str) -> FloatArray:
        """The agent's estimated pose [m, rad] from its observation."""
        assert self.config is not None
        return estimated_pose(observations[agent], self.slices, self.config)

    def ranges(self, observations: Observations, agent: str) -> FloatArray:
        """The agent's laser ranges [m]."""
        assert self.config is not None
        return np.asarray(observations[agent][self.slices["laser"]], dtype=np.float64) * self.config.sensors.range_max_m

    def detects(self, observations: Observations, agent: str, other: str, either: bool = True) -> bool:
        """Whether ``agent`` detects ``other`` (``either``: or is detected by it), from its observation."""
        others = [a for a in self.agents if a != agent]
        k = others.index(other)
        part = observations[agent][self.slices["teammate_detections"]][4 * k : 4 * k + 4]
        return bool(part[0] > 0.5 or (either and part[3] > 0.5))

    def teammate_estimate(self, observations: Observations, agent: str, other: str) -> FloatArray:
        """Position [m] ``other`` communicates, as decoded from ``agent``'s observation."""
        assert self.config is not None
        others = [a for a in self.agents if a != agent]
        k = others.index(other)
        part = observations[agent][self.slices["teammate_estimates"]][5 * k : 5 * k + 2]
        diagonal = math.hypot(self.config.world.width_m, self.config.world.height_m)
        me = self.pose(observations, agent)
        c, s = math.cos(me[2]), math.sin(me[2])
        dx, dy = float(part[0]) * diagonal, float(part[1]) * diagonal
        return np.array([me[0] + c * dx - s * dy, me[1] + s * dx + c * dy])

    def follow(self, observations: Observations, agent: str) -> np.ndarray:
        """Path following with collision avoidance on the estimated pose."""
        return self.followers[agent].command(self.pose(observations, agent), self.ranges(observations, agent))

    def estimated_loops(self, agent: str) -> float:
        """Loops the agent believes it has completed on its reference path."""
        return self.followers[agent].loops

    def at_home(self, agent: str) -> bool:
        """Whether the agent is back where its loop started, as far as it can tell.

        On loops that start in beacon range the mission ends back with the beacon
        (paper 3.3: return to where robot and beacon detect each other): the agent
        must detect the beacon or be detected by it (for ``HOME_SETTLE_S`` before the
        loop counts as closed). A drifted estimate that claims the loop is closed
        short of home keeps the robot on its path.
        Loops out of beacon range (far_loop's scouts) end on the estimate alone.
        """
        start = np.asarray(self.start_poses()[self.agents.index(agent)][:2])
        if np.linalg.norm(start - np.asarray(self.scenario.beacon_xy)) > self.scenario.beacon_range_m:
            return True
        observation = self.last_observations.get(agent)
        if observation is None:
            return False
        detection = observation[self.slices["beacon_detection"]]
        return bool(detection[0] > 0.5 or detection[3] > 0.5)

    @property
    def done(self) -> bool:
        """Every tracked robot has believed it completed ``measure_loop`` loops while back home."""
        return all(self.agents[i] in self.finished for i in self.tracked)
