"""Top views and floor outlines of a layout, in world coordinates, for analysis plots.

``top_view`` returns an image with x to the right and z upwards together with its world
extent, so that agent positions (x, z) can be drawn over it directly::

    img, extent = envs.top_view("MiniWorld-StarMaze-v0")
    plt.imshow(img, extent=extent)          # default origin="upper"
    plt.scatter(positions[:, 0], positions[:, 1], s=1)
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
from pyglet.gl import (
    GL_COLOR_BUFFER_BIT,
    GL_DEPTH_BUFFER_BIT,
    GL_MODELVIEW,
    GL_PROJECTION,
    GLfloat,
    glClear,
    glClearColor,
    glClearDepth,
    glLoadIdentity,
    glLoadMatrixf,
    glMatrixMode,
    glOrtho,
)

from envs.rendering import ColorFrameBuffer

Extent = tuple[float, float, float, float]

# Column-major view matrix looking straight down: eye = (x, -z, y), so screen up is -z.
_LOOK_DOWN = (1, 0, 0, 0, 0, 0, 1, 0, 0, -1, 0, 0, 0, 0, 0, 1)


@contextlib.contextmanager
def _env_from(env: gym.Env | str, seed: int):
    """Yield the unwrapped Miniworld env; an id is made, reset with ``seed`` and closed."""
    if isinstance(env, str):
        made = gym.make(env)
        try:
            made.reset(seed=seed)
            yield _miniworld(made)
        finally:
            made.close()
    else:
        yield _miniworld(env)


def _miniworld(env: gym.Env):
    world = env.unwrapped
    if not hasattr(world, "rooms"):
        raise ValueError(
            f"{type(world).__name__} is not a Miniworld environment (it has no rooms): "
            "pass a MiniWorld-* env or id"
        )
    return world


def floor_polygons(env: gym.Env | str, seed: int = 0) -> list[np.ndarray]:
    """The floor of the layout as convex polygons: a list of (N, 2) (x, z) corner arrays.

    One polygon per Miniworld room, including the short passages Miniworld adds between
    rooms that do not touch. ``env`` is an environment or a gymnasium id.
    """
    with _env_from(env, seed) as world:
        return [room.outline[:, [0, 2]].astype(np.float64) for room in world.rooms]


def room_index(
    polygons: Sequence[np.ndarray] | gym.Env | str, points: np.ndarray, tol: float = 1e-6
) -> np.ndarray:
    """The room each (x, z) point stands in: the index of the first polygon holding it.

    Args:
        polygons: convex (N, 2) polygons as from :func:`floor_polygons` (one per Miniworld
            room, in ``env.rooms`` order), or an env / id.
        points: (P, 2) positions.
        tol: points this close outside an edge still count as inside.

    Returns:
        (P,) int64, -1 where a point lies on no room's floor.
    """
    if isinstance(polygons, gym.Env | str):
        polygons = floor_polygons(polygons)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"points must be (P, 2) (x, z) positions, got shape {points.shape}")
    rooms = np.full(len(points), -1, dtype=np.int64)
    for i, poly in reversed(list(enumerate(polygons))):  # the first polygon holding a point wins
        edges = np.roll(poly, -1, axis=0) - poly  # (N, 2)
        rel = points[:, None, :] - poly[None]  # (P, N, 2)
        cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]  # (P, N)
        following = np.roll(poly, -1, axis=0)
        twice_area = np.sum(poly[:, 0] * following[:, 1] - following[:, 0] * poly[:, 1])
        orientation = np.sign(twice_area)  # Miniworld lists corners clockwise in (x, z)
        lengths = np.linalg.norm(edges, axis=1)
        rooms[np.all(orientation * cross >= -tol * lengths, axis=1)] = i
    return rooms


def inside_layout(
    polygons: Sequence[np.ndarray] | gym.Env | str, points: np.ndarray, tol: float = 1e-6
) -> np.ndarray:
    """Which (x, z) points lie on the floor of the layout: (P,) bool, for ``polygons`` and
    ``points`` as :func:`room_index` takes them."""
    return room_index(polygons, points, tol) >= 0


def _extent(world, width: int, height: int, margin: float) -> Extent:
    """World rectangle around the layout with the aspect ratio of a width x height image."""
    min_x = min(r.min_x for r in world.rooms) - margin
    max_x = max(r.max_x for r in world.rooms) + margin
    min_z = min(r.min_z for r in world.rooms) - margin
    max_z = max(r.max_z for r in world.rooms) + margin
    span_x, span_z = max_x - min_x, max_z - min_z
    if span_x / span_z > width / height:  # too wide: pad z
        pad = (span_x * height / width - span_z) / 2
        min_z, max_z = min_z - pad, max_z + pad
    else:
        pad = (span_z * width / height - span_x) / 2
        min_x, max_x = min_x - pad, max_x + pad
    return float(min_x), float(max_x), float(min_z), float(max_z)


def top_view(
    env: gym.Env | str,
    width: int = 480,
    height: int | None = None,
    *,
    show_box: bool = True,
    show_agent: bool = False,
    margin: float = 1.0,
    seed: int = 0,
) -> tuple[np.ndarray, Extent]:
    """Render the layout from straight above.

    Args:
        env: an environment of this package (its current episode is drawn) or a gymnasium id
            (made, reset with ``seed``, closed).
        width, height: image size; ``height`` defaults to the layout's aspect ratio.
        show_box: draw the red box, if the environment has one.
        show_agent: draw the agent as a red triangle pointing along its heading.
        margin: world units of sky around the layout.

    Returns:
        ``(image, extent)``: image (height, width, 3) uint8 with row 0 at the largest z and
        column 0 at the smallest x, and ``extent = (min_x, max_x, min_z, max_z)`` of the
        pixel edges, the ``extent`` argument of ``plt.imshow`` (origin "upper").
    """
    for name, size in (("width", width), ("height", height)):
        if size is not None and (isinstance(size, bool) or not isinstance(size, int) or size < 1):
            raise ValueError(f"{name} must be a whole number of pixels >= 1, got {size!r}")
    with _env_from(env, seed) as world:
        if height is None:
            min_x, max_x, min_z, max_z = _extent(world, 1, 1, margin)
            height = max(1, round(width * (max_z - min_z) / (max_x - min_x)))
        min_x, max_x, min_z, max_z = _extent(world, width, height, margin)

        world.shadow_window.switch_to()
        frame_buffer = ColorFrameBuffer(width, height, num_samples=4)
        frame_buffer.bind()
        glClearColor(*world.sky_color, 1.0)
        glClearDepth(1.0)
        glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT)
        glMatrixMode(GL_PROJECTION)
        glLoadIdentity()
        glOrtho(min_x, max_x, -max_z, -min_z, -100.0, 100.0)
        glMatrixMode(GL_MODELVIEW)
        glLoadIdentity()
        glLoadMatrixf((GLfloat * 16)(*_LOOK_DOWN))

        hidden = [world.box] if (not show_box and getattr(world, "box", None)) else []
        entities = world.entities
        world.entities = [e for e in entities if all(e is not h for h in hidden)]
        try:
            image = world._render_world(frame_buffer, render_agent=show_agent)
        finally:
            world.entities = entities
            frame_buffer.delete()
    # Rendered with screen-up = -z (row 0 at min_z); flip so that z grows upwards.
    return np.ascontiguousarray(image[::-1]), (min_x, max_x, min_z, max_z)
