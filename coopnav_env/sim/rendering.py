"""pygame-ce rendering, imported only when an env renders.

Draws walls, obstacles, the beacon and its range, robots as cars with heading,
their laser sectors, each robot's particle cloud in its colour, the reference
path (dotted, when ``env.reference_paths`` is set), the true path (solid) and
the estimated path (dashed), as in the paper's figures. Works
headless: ``rgb_array`` needs no display (SDL's dummy video driver is selected
when no display is set).
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

import numpy as np

from coopnav_env.config import CircleObstacle, EnvConfig
from coopnav_env.filter.kinematics import FloatArray

if TYPE_CHECKING:
    from coopnav_env.sim.env import CoopNavEnv

ROBOT_COLOURS = [
    (31, 119, 180),
    (214, 39, 40),
    (44, 160, 44),
    (148, 103, 189),
    (255, 127, 14),
    (140, 86, 75),
    (227, 119, 194),
    (23, 190, 207),
]
MAX_DRAWN_PARTICLES = 300
_MARGIN_PX = 10


class Renderer:
    """Draws a :class:`CoopNavEnv` to an RGB array or a window."""

    def __init__(self, config: EnvConfig, mode: str) -> None:
        if mode == "rgb_array" and not os.environ.get("DISPLAY"):
            os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        import pygame

        self.pygame = pygame
        self.config = config
        self.mode = mode
        width_m, height_m = config.world.width_m, config.world.height_m
        self.scale = (config.render_size_px - 2 * _MARGIN_PX) / width_m
        self.size = (config.render_size_px, round(height_m * self.scale) + 2 * _MARGIN_PX)
        pygame.init()
        self.window = pygame.display.set_mode(self.size) if mode == "human" else None
        self.clock = pygame.time.Clock() if mode == "human" else None
        self.surface = pygame.Surface(self.size)
        self.overlay = pygame.Surface(self.size, pygame.SRCALPHA)

    def to_px(self, xy: FloatArray) -> tuple[int, int]:
        """World point [m] to pixel (y up in the world, down on screen)."""
        return (round(_MARGIN_PX + float(xy[0]) * self.scale), round(self.size[1] - _MARGIN_PX - float(xy[1]) * self.scale))

    def draw(self, env: CoopNavEnv) -> np.ndarray | None:
        """Draw the current state; return ``(H, W, 3)`` uint8 in ``rgb_array`` mode."""
        pg = self.pygame
        world = env.world
        assert world is not None
        self.surface.fill((250, 250, 250))
        self.overlay.fill((0, 0, 0, 0))
        width, height = self.config.world.width_m, self.config.world.height_m
        corners = np.array([(0.0, 0.0), (width, 0.0), (width, height), (0.0, height)])
        pg.draw.polygon(self.surface, (40, 40, 40), [self.to_px(c) for c in corners], width=3)
        for obstacle in world.obstacles:
            if isinstance(obstacle, CircleObstacle):
                radius_px = max(1, int(obstacle.radius_m * self.scale))
                pg.draw.circle(self.surface, (120, 120, 120), self.to_px(np.asarray(obstacle.center_m)), radius_px)
            else:
                pg.draw.polygon(self.surface, (120, 120, 120), [self.to_px(np.asarray(v)) for v in obstacle.vertices_m])
        beacon_px = self.to_px(world.beacon_xy)
        pg.draw.circle(self.overlay, (0, 0, 0, 90), beacon_px, int(self.config.beacon.range_m * self.scale), width=1)
        pg.draw.circle(self.surface, (0, 0, 0), beacon_px, max(3, int(self.config.beacon.radius_m * self.scale)), width=2)
        poses = world.robot_poses()
        particles = env.localizer.filter.particles
        true_paths = np.asarray(env.true_paths)
        estimated_paths = np.asarray(env.estimated_paths)
        for i, path in enumerate(env.reference_paths):
            colour = ROBOT_COLOURS[i % len(ROBOT_COLOURS)]
            for point in np.asarray(path)[:: max(1, len(path) // 300)]:
                self.pygame.draw.circle(self.surface, colour, self.to_px(point), 1)
        for i, pose in enumerate(poses):
            colour = ROBOT_COLOURS[i % len(ROBOT_COLOURS)]
            self._draw_sectors(pose, colour)
            step = max(1, particles.shape[1] // MAX_DRAWN_PARTICLES)
            for particle in particles[i, ::step]:
                self.overlay.set_at(self.to_px(particle), (*colour, 160))
            if len(true_paths) > 1:
                pg.draw.lines(self.surface, colour, False, [self.to_px(p) for p in true_paths[:, i]], width=2)
                self._dashed(estimated_paths[:, i], colour)
            self._draw_car(pose, colour)
            estimate = env.localizer.estimates[i]
            pg.draw.circle(self.surface, colour, self.to_px(estimate), 4, width=1)
        self.surface.blit(self.overlay, (0, 0))
        if self.mode == "human":
            assert self.window is not None and self.clock is not None
            self.window.blit(self.surface, (0, 0))
            pg.event.pump()
            pg.display.flip()
            self.clock.tick(float(env.metadata["render_fps"]))
            return None
        return np.transpose(pg.surfarray.array3d(self.surface), (1, 0, 2)).copy()

    def _draw_car(self, pose: FloatArray, colour: tuple[int, int, int]) -> None:
        robot = self.config.robot
        half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [robot.length_m / 2, robot.width_m / 2]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        corners = [pose[:2] + np.array([c * x - s * y, s * x + c * y]) for x, y in half]
        self.pygame.draw.polygon(self.surface, colour, [self.to_px(p) for p in corners])
        nose = pose[:2] + robot.length_m * np.array([c, s])
        self.pygame.draw.line(self.surface, (0, 0, 0), self.to_px(pose[:2]), self.to_px(nose), width=2)

    def _draw_sectors(self, pose: FloatArray, colour: tuple[int, int, int]) -> None:
        sensors = self.config.sensors
        centres = [0.0] if sensors.full_circle else [0.0, math.pi]
        half = math.pi if sensors.full_circle else sensors.sector_half_width_rad
        for centre in centres:
            angles = np.linspace(pose[2] + centre - half, pose[2] + centre + half, 24)
            arc = [pose[:2] + sensors.range_max_m * np.array([math.cos(a), math.sin(a)]) for a in angles]
            points = [self.to_px(pose[:2])] + [self.to_px(p) for p in arc]
            self.pygame.draw.polygon(self.overlay, (*colour, 25), points)

    def _dashed(self, path: FloatArray, colour: tuple[int, int, int], dash_m: float = 0.4) -> None:
        travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
        for k in range(len(path) - 1):
            if int(travelled[k] / dash_m) % 2 == 0:
                self.pygame.draw.line(self.surface, colour, self.to_px(path[k]), self.to_px(path[k + 1]), width=1)

    def close(self) -> None:
        """Close the window (idempotent)."""
        if self.window is not None:
            self.pygame.display.quit()
            self.window = None
