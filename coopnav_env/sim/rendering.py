"""pygame-ce rendering, imported only when an env renders.

A frame is the arena above a strip that covers nothing of it. The arena shows
walls, obstacles, the beacon and its detection range, robots as cars with
heading, their laser sectors, each robot's particle cloud in its colour, the
true path (solid), the estimated path (dashed, current estimate as a ring),
this step's detections (thin lines along the measured range and bearing) and
the geometry of the ``extra_render`` hook (reference paths, dotted). The strip
shows the simulated time [s], a scale bar [m], the robots' colours and a
legend. Works headless: ``rgb_array`` needs no display (SDL's dummy video
driver is selected when no display is set).

The hook follows VMAS's ``extra_render``: ``env.extra_render`` is ``None`` or a
callable ``env -> Sequence[Polyline]`` drawn over every frame, e.g.
``env.extra_render = ReferencePaths([path.points for path in policy.reference_paths()])``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from coopnav_env.config import CircleObstacle, EnvConfig
from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.filter.measurements import BEACON

if TYPE_CHECKING:
    from coopnav_env.sim.env import CoopNavEnv

Colour = tuple[int, int, int]
ROBOT_COLOURS: list[Colour] = [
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
INK: Colour = (40, 40, 40)
_MARGIN_PX = 10
_DASH_PX = 8  # dash and gap length of a dashed line [px]
_DOT_PX = 6  # spacing of the dots of a dotted line [px]
_HOOK_LEGEND_PX = 160  # room kept on the legend's last row for labels of extra_render geometry
_NICE_LENGTHS_M = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)
Style = Literal["solid", "dashed", "dotted"]
LEGEND: tuple[tuple[str, str], ...] = (
    ("true path", "solid"),
    ("estimate", "estimate"),
    ("reference path", "dotted"),
    ("particles", "particles"),
    ("beacon, range", "beacon"),
    ("detection", "detection"),
    ("laser sector", "sector"),
)
"""``(label, symbol)`` of each legend entry; robots are told apart by colour, keyed beside the time."""


@dataclass(frozen=True)
class Polyline:
    """A line in world coordinates drawn over the frame (what ``extra_render`` returns).

    Attributes:
        points_m: ``(K, 2)`` vertices [m].
        colour: RGB.
        style: ``"solid"``, ``"dashed"`` or ``"dotted"``.
        width_px: line width (dot radius when dotted) [px].
        label: legend entry, or ``None`` for none; drawn in the room kept at the end of the legend (the
            strip's height is fixed for a whole video, so labels beyond that room are left out).
    """

    points_m: FloatArray
    colour: Colour = INK
    style: Style = "solid"
    width_px: int = 1
    label: str | None = None


ExtraRender = Callable[[Any], Sequence[Polyline]]
"""The hook's type: the env in, geometry to draw out."""


@dataclass(frozen=True)
class ReferencePaths:
    """``extra_render`` hook that draws one reference path per robot, dotted in the robot's colour.

    A dataclass rather than a closure so that an env holding it still pickles.

    Attributes:
        paths: one ``(K, 2)`` path [m] per robot, in agent order.
    """

    paths: Sequence[FloatArray]

    def __call__(self, env: Any = None) -> list[Polyline]:
        return [
            Polyline(np.asarray(path, dtype=float), robot_colour(i), "dotted", 1, "reference path")
            for i, path in enumerate(self.paths)
        ]


def robot_colour(index: int) -> Colour:
    """The colour robot ``index`` is drawn in."""
    return ROBOT_COLOURS[index % len(ROBOT_COLOURS)]


def render_fps(config: EnvConfig) -> float:
    """Frames per second of real time: one frame per control period, ``1 / dt_s`` [1/s]."""
    return 1.0 / config.dt_s


def scale_bar_length_m(width_m: float) -> float:
    """The longest of 0.1, 0.2, 0.5, 1, 2, 5, ... [m] not above a fifth of the arena width [m]."""
    fitting = [length for length in _NICE_LENGTHS_M if length <= width_m / 5]
    return fitting[-1] if fitting else _NICE_LENGTHS_M[0]


def extra_geometry(env: Any) -> list[Polyline]:
    """What the env's ``extra_render`` hook returns (nothing without a hook)."""
    hook = getattr(env, "extra_render", None)
    return list(hook(env)) if callable(hook) else []


class Renderer:
    """Draws a :class:`CoopNavEnv` to an RGB array or a window.

    Args:
        config: the env's config (arena size [m], ``render_size_px``, robot and sensor geometry).
        mode: ``"rgb_array"`` or ``"human"``.
    """

    def __init__(self, config: EnvConfig, mode: str) -> None:
        if mode == "rgb_array" and not os.environ.get("DISPLAY"):
            os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        import pygame

        self.pygame = pygame
        self.config = config
        self.mode = mode
        width_m, height_m = config.world.width_m, config.world.height_m
        width_px = config.render_size_px
        self.scale = (width_px - 2 * _MARGIN_PX) / width_m
        self.arena_height_px = round(height_m * self.scale) + 2 * _MARGIN_PX
        pygame.display.init()  # display and fonts only: pygame.init() would also open audio
        pygame.font.init()
        self.font = pygame.font.Font(None, max(12, min(20, width_px // 45)))
        self.row_px = max(self.font.get_linesize(), self.font.get_height()) + 6
        self.time_px = self.font.size("t = 00000.0 s")[0]  # fixed, so nothing beside the time moves as it grows
        self.legend = self._layout_legend(width_px)
        strip_px = (1 + self.hook_legend_at[0]) * self.row_px + self.row_px + _MARGIN_PX
        height_px = self.arena_height_px + strip_px
        self.size = (width_px, height_px + (-height_px) % 16)  # video encoders want sizes in 16 px blocks
        self.window = pygame.display.set_mode(self.size) if mode == "human" else None
        self.clock = pygame.time.Clock() if mode == "human" else None
        self.surface = pygame.Surface(self.size)
        self.overlay = pygame.Surface(self.size, pygame.SRCALPHA)

    def to_px(self, xy: FloatArray) -> tuple[int, int]:
        """World point [m] to pixel (y up in the world, down on screen)."""
        x, y = self.to_px_array(np.asarray(xy, dtype=float)[:2])[0]
        return x, y

    def to_px_array(self, points: FloatArray) -> list[list[int]]:
        """``(K, 2)`` world points [m] to pixels, vectorized."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        bottom = self.arena_height_px - _MARGIN_PX
        px = np.column_stack([_MARGIN_PX + points[:, 0] * self.scale, bottom - points[:, 1] * self.scale])
        return np.rint(px).astype(int).tolist()  # type: ignore[no-any-return]

    def draw(self, env: CoopNavEnv) -> np.ndarray | None:
        """Draw the current state; return ``(H, W, 3)`` uint8 in ``rgb_array`` mode."""
        pg = self.pygame
        world = env.world
        assert world is not None
        self.surface.fill((250, 250, 250))
        self.overlay.fill((0, 0, 0, 0))
        width, height = self.config.world.width_m, self.config.world.height_m
        corners = np.array([(0.0, 0.0), (width, 0.0), (width, height), (0.0, height)])
        pg.draw.polygon(self.surface, INK, self.to_px_array(corners), width=3)
        for obstacle in world.obstacles:
            if isinstance(obstacle, CircleObstacle):
                radius_px = max(1, int(obstacle.radius_m * self.scale))
                pg.draw.circle(self.surface, (120, 120, 120), self.to_px(np.asarray(obstacle.center_m)), radius_px)
            else:
                pg.draw.polygon(self.surface, (120, 120, 120), self.to_px_array(np.asarray(obstacle.vertices_m)))
        poses = world.robot_poses()
        # Translucent layers go through the overlay: pygame draws replace its pixels, so each layer is blitted
        # before the next is drawn (sectors under everything, lines and clouds over the paths).
        for i, pose in enumerate(poses):
            self._draw_sectors(pose, robot_colour(i))
        self.surface.blit(self.overlay, (0, 0))
        self.overlay.fill((0, 0, 0, 0))
        beacon_px = self.to_px(world.beacon_xy)
        pg.draw.circle(self.surface, (0, 0, 0), beacon_px, max(3, int(self.config.beacon.radius_m * self.scale)), width=2)
        extras = extra_geometry(env)
        for line in extras:
            self.polyline(line.points_m, line.colour, line.style, line.width_px)
        true_paths = np.asarray(env.true_paths)
        estimated_paths = np.asarray(env.estimated_paths)
        for i, pose in enumerate(poses):
            colour = robot_colour(i)
            self.polyline(true_paths[:, i], colour, "solid", 2)
            self.polyline(estimated_paths[:, i], colour, "dashed", 1)
            self._draw_car(pose, colour)
            pg.draw.circle(self.surface, colour, self.to_px(env.localizer.estimates[i]), 4, width=1)
        pg.draw.circle(self.overlay, (0, 0, 0, 90), beacon_px, int(self.config.beacon.range_m * self.scale), width=1)
        self._draw_detections(world.beacon_xy, poses, env.last_detections)
        particles = env.localizer.filter.particles
        step = max(1, particles.shape[1] // MAX_DRAWN_PARTICLES)
        for i in range(len(poses)):
            for point in self.to_px_array(particles[i, ::step, :2]):
                self.overlay.set_at(point, (*robot_colour(i), 160))
        self.surface.blit(self.overlay, (0, 0))
        self._draw_strip(env.num_cycles * self.config.dt_s, len(poses), extras)
        if self.mode == "human":
            assert self.window is not None and self.clock is not None
            self.window.blit(self.surface, (0, 0))
            pg.event.pump()
            pg.display.flip()
            self.clock.tick(float(env.metadata["render_fps"]))
            return None
        return np.transpose(pg.surfarray.array3d(self.surface), (1, 0, 2)).copy()

    def polyline(self, points_m: FloatArray, colour: Colour, style: Style, width_px: int = 1) -> None:
        """Draw a ``(K, 2)`` line [m] solid, dashed or dotted (dashes and dots spaced along the arc length)."""
        points = np.asarray(points_m, dtype=float).reshape(-1, 2)
        if len(points) < 2:
            return
        travelled = self.scale * np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])  # [px]
        if style == "solid":
            self.pygame.draw.lines(self.surface, colour, False, self.to_px_array(points), width=width_px)
            return
        spacing = _DASH_PX if style == "dashed" else _DOT_PX
        at = np.union1d(travelled, np.arange(0.0, travelled[-1], spacing))  # the vertices plus every dash or dot start
        dense = np.column_stack([np.interp(at, travelled, points[:, 0]), np.interp(at, travelled, points[:, 1])])
        if style == "dotted":
            for dot in self.to_px_array(dense[np.isin(at, np.arange(0.0, travelled[-1], spacing))]):
                self.pygame.draw.circle(self.surface, colour, dot, width_px)
            return
        on = ((at[:-1] + at[1:]) / 2 // spacing) % 2 == 0  # a piece is drawn when its middle lies in a dash
        edges = np.flatnonzero(np.diff(np.concatenate([[False], on, [False]]).astype(int)))
        for start, stop in zip(edges[::2], edges[1::2], strict=True):  # runs of drawn pieces
            self.pygame.draw.lines(self.surface, colour, False, self.to_px_array(dense[start : stop + 1]), width=width_px)

    def _draw_detections(self, beacon_xy: FloatArray, poses: FloatArray, detections: Any) -> None:
        """A line from each observer along each detection's measured range and bearing (the beacon's frame has heading 0)."""
        origins = np.vstack([np.asarray(beacon_xy)[None, :2], poses[:, :2]])
        headings = np.concatenate([[0.0], poses[:, 2]])
        observers, targets = np.nonzero(detections.visible)
        angles = headings[observers] + detections.bearings[observers, targets]
        directions = np.column_stack([np.cos(angles), np.sin(angles)])
        ends = origins[observers] + detections.ranges[observers, targets, None] * directions
        for a, start, end in zip(observers.tolist(), self.to_px_array(origins[observers]), self.to_px_array(ends), strict=True):
            colour = (0, 0, 0) if a == BEACON else robot_colour(a - 1)
            self.pygame.draw.line(self.overlay, (*colour, 170), start, end, width=1)

    def _draw_car(self, pose: FloatArray, colour: Colour) -> None:
        robot = self.config.robot
        half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [robot.length_m / 2, robot.width_m / 2]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        corners = pose[:2] + half @ np.array([[c, s], [-s, c]])
        self.pygame.draw.polygon(self.surface, colour, self.to_px_array(corners))
        nose = pose[:2] + robot.length_m * np.array([c, s])
        self.pygame.draw.line(self.surface, (0, 0, 0), self.to_px(pose[:2]), self.to_px(nose), width=2)

    def _draw_sectors(self, pose: FloatArray, colour: Colour) -> None:
        sensors = self.config.sensors
        centres = [0.0] if sensors.full_circle else [0.0, math.pi]
        half = math.pi if sensors.full_circle else sensors.sector_half_width_rad
        for centre in centres:
            angles = np.linspace(pose[2] + centre - half, pose[2] + centre + half, 24)
            arc = pose[:2] + sensors.range_max_m * np.column_stack([np.cos(angles), np.sin(angles)])
            self.pygame.draw.polygon(self.overlay, (*colour, 25), [self.to_px(pose[:2]), *self.to_px_array(arc)])

    # -- the strip below the arena ---------------------------------------------
    def _entry_px(self, label: str) -> int:
        """Width of a legend entry: symbol, label and gap [px]."""
        return 30 + self.font.size(label)[0] + 14

    def _layout_legend(self, width_px: int) -> list[tuple[int, int, str, str]]:
        """``(row, x, label, symbol)`` per entry, wrapped to the frame width; sets where the last row ends."""
        placed, row, x = [], 0, _MARGIN_PX
        for label, symbol in LEGEND:
            if x + self._entry_px(label) > width_px - _MARGIN_PX and x > _MARGIN_PX:
                row, x = row + 1, _MARGIN_PX
            placed.append((row, x, label, symbol))
            x += self._entry_px(label)
        if x + _HOOK_LEGEND_PX > width_px - _MARGIN_PX:  # keep room for the hook's own entries
            row, x = row + 1, _MARGIN_PX
        self.hook_legend_at = (row, x)
        return placed

    def _row_y(self, legend_row: int) -> int:
        """Centre line of a legend row [px] (row -1 is the time and scale bar row)."""
        return self.arena_height_px + (legend_row + 1) * self.row_px + self.row_px // 2 + 2

    def _text(self, text: str, x: int, y: int) -> int:
        """Draw ``text`` with its left end at ``x``, centred on row line ``y``; return its right end."""
        image = self.font.render(text, True, INK)
        self.surface.blit(image, (x, y - image.get_height() // 2))
        return x + image.get_width()

    def _draw_strip(self, time_s: float, n_robots: int, extras: Sequence[Polyline]) -> None:
        pg = self.pygame
        top = self.arena_height_px
        pg.draw.rect(self.surface, (255, 255, 255), (0, top, self.size[0], self.size[1] - top))
        y = self._row_y(-1)
        self._text(f"t = {time_s:.1f} s", _MARGIN_PX, y)
        x = _MARGIN_PX + self.time_px + 10
        length_m = scale_bar_length_m(self.config.world.width_m)
        bar_px = round(length_m * self.scale)
        pg.draw.line(self.surface, INK, (x, y + 4), (x + bar_px, y + 4), width=3)
        for end in (x, x + bar_px):
            pg.draw.line(self.surface, INK, (end, y - 2), (end, y + 6), width=1)
        x = self._text(f"{length_m:g} m", x + bar_px + 6, y) + 20
        for i in range(n_robots):
            if x + 80 > self.size[0]:
                break
            pg.draw.rect(self.surface, robot_colour(i), (x, y - 5, 10, 10))
            x = self._text(f"robot_{i}", x + 14, y) + 12
        for row, x, label, symbol in self.legend:
            self._draw_symbol(symbol, x, self._row_y(row))
            self._text(label, x + 30, self._row_y(row))
        labels, (row, x) = {label for label, _ in LEGEND}, self.hook_legend_at
        y = self._row_y(row)
        for line in extras:  # the hook's own entries, in the room left on the last row
            if line.label is None or line.label in labels or x + self._entry_px(line.label) > self.size[0] - _MARGIN_PX:
                continue
            labels.add(line.label)
            self._draw_symbol(line.style, x, y, line.colour)
            self._text(line.label, x + 30, y)
            x += self._entry_px(line.label)

    def _draw_symbol(self, symbol: str, x: int, y: int, colour: Colour = (90, 90, 90)) -> None:
        pg, grey = self.pygame, colour
        if symbol == "solid":
            pg.draw.line(self.surface, grey, (x, y), (x + 24, y), width=2)
        elif symbol == "dashed":
            for start in (x, x + 10, x + 20):
                pg.draw.line(self.surface, grey, (start, y), (start + 5, y), width=1)
        elif symbol == "estimate":
            for start in (x, x + 10):
                pg.draw.line(self.surface, grey, (start, y), (start + 5, y), width=1)
            pg.draw.circle(self.surface, grey, (x + 21, y), 4, width=1)
        elif symbol == "dotted":
            for dx in range(0, 25, 5):
                pg.draw.circle(self.surface, grey, (x + dx, y), 1)
        elif symbol == "particles":
            for dx, dy in ((2, -3), (7, 2), (12, -1), (17, 3), (21, -2), (10, 4)):
                self.surface.set_at((x + dx, y + dy), grey)
        elif symbol == "beacon":
            pg.draw.circle(self.surface, (0, 0, 0), (x + 6, y), 4, width=2)
            pg.draw.arc(self.surface, (150, 150, 150), (x - 8, y - 12, 34, 24), -0.9, 0.9, width=1)
        elif symbol == "detection":
            pg.draw.line(self.surface, grey, (x, y + 4), (x + 24, y - 4), width=1)
        else:  # laser sector
            pg.draw.polygon(self.surface, (225, 225, 225), [(x, y), (x + 24, y - 6), (x + 24, y + 6)])

    def close(self) -> None:
        """Close the window (idempotent)."""
        if self.window is not None:
            self.pygame.display.quit()
            self.window = None
