"""What the paper's environments share, on top of Miniworld's ``MiniWorldEnv``.

- three actions: 0 turn left, 1 turn right, 2 move forward (Miniworld's 15 degree turn and
  fixed forward step);
- an optional red box target: reaching it (Miniworld's ``near``) ends the episode with reward
  ``1 - 0.2 * step_count / max_episode_steps``; without a box the episode only ends at the limit;
- ground truth in ``info`` after every ``reset`` and ``step``: ``info["pos"]``, the agent's
  (x, z) as a float64 array of shape (2,), and ``info["heading"]``, its heading in [0, 2 pi)
  (Miniworld's ``agent.dir``: the agent faces the (x, z) direction (cos h, -sin h)); at an
  episode's last step also ``info["ended_in_start_room"]``, whether the agent stands in the
  room (the StarMaze hub or an arm, a WallGap half or the gap's passage) it began in, and,
  where there is a box, ``info["box_in_start_room"]``, whether the box stands in that room,
  and ``info["box_seen"]``, whether the box came into view at some step, the last frame
  included (its centre within the camera's horizontal field of view, no wall between);
- a per-environment OpenGL display list, so several environments in one process (e.g. a
  vectorised SB3 env) each render their own world (upstream compiles every world into list 1);
- a layout built once: subclasses add their rooms in ``_gen_rooms`` and place the box, props
  and agent in ``_place_entities``; later resets reuse the rooms, their geometry and the
  compiled display list, and only place the entities again (Miniworld rebuilds everything,
  which made a StarMazeArm reset cost as much as 23 steps). Not with ``domain_rand``, whose textures
  change from episode to episode;
- a faster observation frame buffer (:mod:`envs.rendering`).
"""

from __future__ import annotations

# ruff: noqa: E402
import contextlib
import io
import math
import sys
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.headless import import_miniworld, wants_headless
from envs.registration import ENV_IDS, register_envs

# Miniworld opens its OpenGL context when first imported (with a clear error where there is
# none), and registers its own MiniWorld-WallGap-v0: this package's ids are set aside for it
# and registered again after, so the imports below come after this code (E402 for the file)
for env_id in ENV_IDS:
    gym.envs.registry.pop(env_id, None)
try:
    import_miniworld()
finally:  # the ids stay registered when there is no OpenGL
    register_envs()

from miniworld.entity import Box, Entity
from miniworld.miniworld import MiniWorldEnv
from pyglet.gl import (
    GL_AMBIENT,
    GL_AMBIENT_AND_DIFFUSE,
    GL_COLOR_MATERIAL,
    GL_COMPILE,
    GL_DIFFUSE,
    GL_FRONT_AND_BACK,
    GL_LIGHT0,
    GL_LIGHTING,
    GL_POSITION,
    GL_SMOOTH,
    GL_TEXTURE_2D,
    GLfloat,
    glCallList,
    glColorMaterial,
    glDeleteLists,
    glEnable,
    glEndList,
    glGenLists,
    glLightfv,
    glNewList,
    glShadeModel,
)

from envs.rendering import ColorFrameBuffer
from envs.textures import preload_texture

TWO_PI = 2.0 * math.pi
#: the name of each action, by index: Miniworld's first three
ACTION_NAMES = tuple(
    a.name.replace("_", " ") for a in MiniWorldEnv.Actions if a <= MiniWorldEnv.Actions.move_forward
)


def agent_ground_truth(agent) -> dict:
    """``{"pos": (x, z) float64, "heading": in [0, 2 pi)}`` of any Miniworld agent."""
    return {
        "pos": agent.pos[[0, 2]].astype(np.float64),
        "heading": float(np.mod(agent.dir, TWO_PI)),
    }


@dataclass
class _Layout:
    """The parts of a world that stay the same from reset to reset."""

    rooms: list
    wall_segs: np.ndarray
    room_probs: np.ndarray


def _crosses(walls: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the segment ``a`` -> ``b`` (2,) properly crosses one of ``walls`` (n, 2, 2)."""

    def side(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        # the sign of the cross product (q - p) x (r - p): which side of p -> q r lies on
        return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (
            r[..., 0] - p[..., 0]
        )

    start, end = walls[:, 0], walls[:, 1]
    apart = side(start, end, a) * side(start, end, b) < 0  # a and b on either side of the wall
    return bool(np.any(apart & (side(a, b, start) * side(a, b, end) < 0)))


@contextlib.contextmanager
def _quiet_multisample_fallback():
    """Drop Miniworld's "Falling back to num_samples=..." prints, keep any other output."""
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        yield
    for line in captured.getvalue().splitlines():
        if not line.startswith("Falling back to"):
            print(line, file=sys.stdout)


def _check_options(options: dict) -> None:
    """ValueError for frame sizes below one pixel or a window on a machine without a display
    (rendering here is headless EGL: ``render_mode="human"`` would show nothing)."""
    for name in ("obs_width", "obs_height", "window_width", "window_height"):
        value = options.get(name)
        if value is not None and not (isinstance(value, int | np.integer) and value >= 1):
            raise ValueError(f"{name} must be a whole number of pixels >= 1, got {value!r}")
    if options.get("render_mode") == "human" and wants_headless():
        raise ValueError(
            'render_mode="human" opens a window, but this process renders headless (EGL): '
            'use render_mode="rgb_array" for frames, or experiments.evaluate --video'
        )


class NavigationEnv(MiniWorldEnv):
    """Base class: subclasses add rooms in ``_gen_rooms``, place entities in ``_place_entities``
    and set ``self.box`` (or None) there.

    Args:
        max_episode_steps: episode limit (truncation).
        **kwargs: Miniworld options (``obs_width``, ``obs_height``, ``render_mode``,
            ``domain_rand``, ``params``, ...).
    """

    def __init__(self, max_episode_steps: int, **kwargs):
        self.box: Box | None = None
        self._start_room = self._box_room = -1
        self._box_seen = False
        self._static_list = 0
        self._static_key: tuple | None = None  # what the display list was compiled from
        self._layout: _Layout | None = None
        _check_options(kwargs)
        with _quiet_multisample_fallback():
            MiniWorldEnv.__init__(self, max_episode_steps=max_episode_steps, **kwargs)
        self.action_space = spaces.Discrete(len(ACTION_NAMES))
        height, width, _ = self.observation_space.shape
        self.obs_fb = ColorFrameBuffer(width, height)

    # ----- ground truth and the task -----------------------------------------------------------

    def ground_truth(self) -> dict:
        """The agent's ``pos`` (x, z) and ``heading`` in [0, 2 pi)."""
        return agent_ground_truth(self.agent)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None and not (isinstance(seed, (int, np.integer)) and seed >= 0):
            raise ValueError(f"seed must be a whole number >= 0 or None, got {seed!r}")
        obs, info = super().reset(seed=seed, options=options)
        self._start_room = self._room_of(self.agent.pos)
        self._box_room = -1 if self.box is None else self._room_of(self.box.pos)
        self._box_seen = self._box_in_view()
        return obs, {**info, **self.ground_truth()}

    def _room_of(self, pos: np.ndarray) -> int:
        """The index in ``self.rooms`` of the room that holds ``pos`` (x, y, z) (-1: none)."""
        return next((i for i, r in enumerate(self.rooms) if r.point_inside(pos)), -1)

    def _box_in_view(self) -> bool:
        """Whether the box's centre lies within the camera's horizontal field of view with no
        wall between it and the agent (the camera taken at the agent's position, level: not
        exact under ``domain_rand``, which shifts and tilts it; only walls hide the box)."""
        if self.box is None:
            return False
        height, width, _ = self.observation_space.shape
        half_fov = math.atan(math.tan(math.radians(self.agent.cam_fov_y) / 2) * width / height)
        eye, box = self.agent.pos[[0, 2]], self.box.pos[[0, 2]]
        to_box = box - eye
        if float(to_box @ self.agent.dir_vec[[0, 2]]) < math.cos(half_fov) * np.hypot(*to_box):
            return False
        return not _crosses(self.wall_segs[:, :, [0, 2]], eye, box)

    def step(self, action):
        if not self.action_space.contains(action):
            expected = ", ".join(f"{i} ({name})" for i, name in enumerate(ACTION_NAMES))
            raise ValueError(f"invalid action {action!r}: expected one of {expected}")
        obs, reward, terminated, truncated, info = super().step(action)
        if self.box is not None and self.near(self.box):
            reward, terminated, truncated = self._reward(), True, False
        info = {**info, **self.ground_truth()}
        self._box_seen = self._box_seen or self._box_in_view()
        if terminated or truncated:  # once an episode, not at every step
            info["ended_in_start_room"] = self._room_of(self.agent.pos) == self._start_room
            if self.box is not None:
                info["box_in_start_room"] = self._box_room == self._start_room >= 0
                info["box_seen"] = self._box_seen
        return obs, reward, terminated, truncated, info

    # ----- the world: rooms once, entities every reset -----------------------------------------

    def _gen_rooms(self) -> None:
        """Add the rooms and connect them (``add_room``, ``connect_rooms``); no randomness."""
        raise NotImplementedError

    def _place_entities(self) -> None:
        """Place the box, static props and the agent: every reset, from ``np_random``."""
        raise NotImplementedError

    def _gen_world(self):
        if self._layout is None or self.domain_rand:
            self._gen_rooms()
        else:
            self.rooms.extend(self._layout.rooms)
            self.wall_segs, self.room_probs = self._layout.wall_segs, self._layout.room_probs
        self._place_entities()

    # ----- placement ----------------------------------------------------------------------------

    def random_heading(self, low: float = -math.pi, high: float = math.pi) -> float:
        """A heading drawn uniformly from [low, high) with the environment's generator."""
        return float(self.np_random.uniform(low, high))

    def place_anywhere(self, ent: Entity, dir: float | None = None) -> Entity:
        """Place ``ent`` uniformly over the free floor of the whole layout.

        Miniworld's ``place_entity`` first picks a room by bounding-box area, which is not
        uniform over the floor when rooms are rotated or overlap; this samples the layout's
        bounding box and rejects points outside every room or too close to a wall or entity.
        """
        if len(self.wall_segs) == 0:
            self._gen_static_data()
        low = np.min([[r.min_x, r.min_z] for r in self.rooms], axis=0)
        high = np.max([[r.max_x, r.max_z] for r in self.rooms], axis=0)
        while True:
            x, z = self.np_random.uniform(low, high)
            pos = np.array([x, 0.0, z])
            if not any(room.point_inside(pos) for room in self.rooms):
                continue
            if self.intersect(ent, pos, ent.radius):
                continue
            break
        heading = self.random_heading() if dir is None else dir
        return self.place_entity(ent, pos=pos, dir=heading)

    # ----- rendering ----------------------------------------------------------------------------

    def _gen_static_data(self):
        for room in self.rooms:
            names = {room.floor_tex_name, room.ceil_tex_name, room.wall_tex_name}
            for name in names | set(getattr(room, "wall_tex_names", ())):
                preload_texture(name)
        super()._gen_static_data()
        if not self.domain_rand:
            self._layout = _Layout(list(self.rooms), self.wall_segs, self.room_probs)

    def _render_static(self):
        """Compile rooms, lights and static entities into this environment's display list.

        The list is kept when nothing it draws has changed since it was compiled.
        """
        static = tuple(
            (type(e).__name__, getattr(e, "mesh_name", None), tuple(e.pos), e.dir, e.height)
            for e in self.entities
            if e.is_static
        )
        lights = (tuple(self.light_pos), tuple(self.light_ambient), tuple(self.light_color))
        key = (tuple(map(id, self.rooms)), static, lights)
        if self._static_list and key == self._static_key:
            return
        self._static_key = key
        if self._static_list:
            glDeleteLists(self._static_list, 1)
        self._static_list = glGenLists(1)
        if self._static_list == 1:  # leave list 1 to upstream Miniworld envs, which always use it
            self._static_list = glGenLists(1)
        glNewList(self._static_list, GL_COMPILE)

        # Same light set-up as upstream, including its light position: Miniworld passes
        # `light_pos + [1]` (numpy adds 1 to each coordinate) as three floats, so w = 0 and
        # the light is directional. Kept so that images match Miniworld's.
        glLightfv(GL_LIGHT0, GL_POSITION, (GLfloat * 4)(*(self.light_pos + [1])))
        glLightfv(GL_LIGHT0, GL_AMBIENT, (GLfloat * 4)(*self.light_ambient))
        glLightfv(GL_LIGHT0, GL_DIFFUSE, (GLfloat * 4)(*self.light_color))
        glEnable(GL_LIGHTING)
        glEnable(GL_LIGHT0)
        glShadeModel(GL_SMOOTH)
        glEnable(GL_COLOR_MATERIAL)
        glColorMaterial(GL_FRONT_AND_BACK, GL_AMBIENT_AND_DIFFUSE)

        glEnable(GL_TEXTURE_2D)
        for room in self.rooms:
            room._render()
        for ent in self.entities:
            if ent.is_static:
                ent.render()
        glEndList()

    def _render_world(self, frame_buffer, render_agent):
        glCallList(self._static_list)
        for ent in self.entities:
            if not ent.is_static and ent is not self.agent:
                ent.render()
        if render_agent:
            self.agent.render()
        return frame_buffer.resolve()

    def close(self):
        if self._static_list:
            self.shadow_window.switch_to()
            glDeleteLists(self._static_list, 1)
            self._static_list = 0
        super().close()
