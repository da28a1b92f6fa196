"""The scripted-policy interface shared by every baseline.

Usage (one episode)::

    policy = make_policy("master_slaves", get_scenario("big_loop"), n_robots=3)
    env = coopnav_env.parallel_env(**policy.env_kwargs(seed))   # the team, its fusion roles in the config
    observations, _ = env.reset(seed=seed)
    policy.bind(env)           # reads the static config and observation layout; writes nothing
    policy.reset(observations)
    while env.agents and not policy.done:
        observations, *_ = env.step(policy.act(observations))

The team (start poses, paths, required loops, fusion roles, filter options, time
budget) is a :class:`coopnav_env.tasks.teams.Team`, so the same team runs on the
plain env and on the task envs (``coopnav_env.tasks.<scenario>_v0``, ``team=<strategy>``).
A policy sees only what its robots could know: the scenario (map-free: paths,
beacon position, team layout), static sensor geometry, and each step's
observations (own laser scan, own belief, detections, communicated teammate
estimates), decoded by the env's :class:`ObservationLayout`. ``act`` never receives ``info``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from functools import cached_property
from typing import Any, Protocol

import numpy as np

from coopnav_env import (
    EnvConfig,
    FloatArray,
    NavigationGains,
    ObservationLayout,
    ObservationView,
    Path,
    PathFollower,
    Scenario,
    Team,
    laser_ray_angles,
    make_team,
)

Observations = dict[str, np.ndarray]
Actions = dict[str, np.ndarray]
STOP = np.zeros(2, dtype=np.float32)
HOME_SETTLE_S = 2.0  # a loop ends after the beacon has been in touch this long [s]


class BindableEnv(Protocol):
    """What :meth:`ScriptedPolicy.bind` reads: the static config, the layout and the agents."""

    config: EnvConfig
    possible_agents: list[str]

    @property
    def observation_layout(self) -> ObservationLayout: ...


class ScriptedPolicy(ABC):
    """Base of the scripted baselines: a team (:meth:`build_team`) and a controller.

    Args:
        scenario: world, beacon and reference paths.
        gains: navigation gains for every robot.
    """

    name = "scripted"

    def __init__(self, scenario: Scenario, gains: NavigationGains | None = None) -> None:
        self.scenario = scenario
        self.gains = gains or NavigationGains()
        self.config: EnvConfig | None = None
        self.layout: ObservationLayout | None = None
        self.agents: list[str] = []
        self.followers: dict[str, PathFollower] = {}
        self.last_observations: Observations = {}
        self.finished: set[str] = set()
        self.home_steps: dict[str, int] = {}

    # -- team layout -------------------------------------------------------
    def build_team(self) -> Team:
        """The strategy's team (``coopnav_env.tasks.teams``, by this policy's name)."""
        return make_team(self.name, self.scenario, cruise_frac=self.gains.speed_frac)

    @cached_property
    def team(self) -> Team:
        return self.build_team()

    def start_poses(self) -> list[tuple[float, float, float]]:
        """Start pose of each robot [m, rad] (known to the robots: the filters start there)."""
        return list(self.team.start_poses)

    def reference_paths(self) -> list[Path]:
        """The closed reference path of each robot."""
        return list(self.team.paths)

    @property
    def tracked(self) -> list[int]:
        """Robots whose localization error the strategy is judged on (the team's required loops)."""
        return [i for i, required in enumerate(self.team.required) if required]

    @property
    def measure_loop(self) -> int:
        """Which loop the metrics cover (1 = the first; far_loop uses the second, see docs)."""
        return self.team.measure_loop

    def time_budget_s(self) -> float:
        """Simulated time after which the experiment gives up [s]."""
        return self.team.time_budget_s

    def env_kwargs(self, seed: int, **overrides: Any) -> dict[str, Any]:
        """``coopnav_env.parallel_env`` kwargs: the scenario with this team (see :meth:`Team.env_kwargs`)."""
        return self.team.env_kwargs(seed, **overrides)

    # -- episode -----------------------------------------------------------
    def bind(self, env: BindableEnv) -> None:
        """Read the env's static config, observation layout and agents (after ``env.reset``)."""
        self.config = env.config
        self.layout = env.observation_layout
        self.agents = list(env.possible_agents)

    def reset(self, observations: Observations) -> None:
        """Start an episode from the first observations."""
        if self.config is None:
            raise RuntimeError("call policy.bind(env) after env.reset() and before policy.reset()")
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
    def view(self, observations: Observations, agent: str) -> ObservationView:
        """The agent's observation, decoded."""
        assert self.layout is not None
        return self.layout.decode(observations[agent])

    def pose(self, observations: Observations, agent: str) -> FloatArray:
        """The agent's estimated pose [m, rad] from its observation."""
        return self.view(observations, agent).pose

    def ranges(self, observations: Observations, agent: str) -> FloatArray:
        """The agent's laser ranges [m]."""
        return self.view(observations, agent).ranges_m

    def _teammate_index(self, agent: str, other: str) -> int:
        return [a for a in self.agents if a != agent].index(other)

    def detects(self, observations: Observations, agent: str, other: str, either: bool = True) -> bool:
        """Whether ``agent`` detects ``other`` (``either``: or is detected by it), from its observation."""
        return self.view(observations, agent).detects(self._teammate_index(agent, other), either)

    def teammate_estimate(self, observations: Observations, agent: str, other: str) -> FloatArray:
        """Position [m] ``other`` communicates, as decoded from ``agent``'s observation."""
        return self.view(observations, agent).teammate_position_m(self._teammate_index(agent, other))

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
        assert self.layout is not None
        view = self.layout.decode(observation)
        return view.sees_beacon or view.seen_by_beacon

    @property
    def done(self) -> bool:
        """Every tracked robot has believed it completed ``measure_loop`` loops while back home."""
        return all(self.agents[i] in self.finished for i in self.tracked)
