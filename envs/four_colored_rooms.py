"""FourColoredRooms: four 6 x 6 rooms with a distinct texture on every wall.

Each room has one hue and each of its walls a different brightness of it, so that no two views
look alike despite the symmetric layout. The textures are generated in code (mean colour plus
fixed-seed grain, :func:`envs.textures.paper_texture`). Walls are numbered in the order of
Miniworld's rectangle outline: 1 the x = max_x wall, 2 the z = min_z wall, 3 the x = min_x
wall, 4 the z = max_z wall. The 2-unit passages between rooms take the texture of the wall
they leave from in the first room of each connected pair. Agent and box are placed uniformly
over the free floor, the agent with a random heading.
"""

from __future__ import annotations

import numpy as np
from gymnasium import utils
from miniworld.entity import Box

from envs.base import NavigationEnv
from envs.registration import MAX_EPISODE_STEPS as LIMITS
from envs.rooms import PerWallTextureRoom
from envs.textures import is_registered, paper_texture, register_texture

# room name: ((min_x, max_x, min_z, max_z), mean RGB of walls 1-4)
ROOMS = {
    "top_left": (
        (-7, -1, 1, 7),
        ((183, 176, 161), (122, 113, 95), (62, 56, 46), (227, 223, 213)),
    ),
    "top_right": (
        (1, 7, 1, 7),
        ((125, 130, 178), (194, 199, 231), (78, 82, 131), (44, 47, 84)),
    ),
    "bottom_right": (
        (1, 7, -7, -1),
        ((201, 131, 131), (238, 201, 201), (159, 79, 79), (109, 40, 40)),
    ),
    "bottom_left": (
        (-7, -1, -7, -1),
        ((173, 150, 77), (232, 221, 157), (128, 102, 44), (82, 62, 24)),
    ),
}
# (first room, second room, opening along the shared side); openings are 2.2 high.
OPENINGS = (
    ("top_left", "top_right", {"min_z": 3, "max_z": 5}),
    ("top_right", "bottom_right", {"min_x": 3, "max_x": 5}),
    ("bottom_right", "bottom_left", {"min_z": -5, "max_z": -3}),
    ("bottom_left", "top_left", {"min_x": -5, "max_x": -3}),
)
OPENING_HEIGHT = 2.2
MAX_EPISODE_STEPS = LIMITS["fourcoloredrooms"]
TEXTURE_SEED = 20240  # grain of wall w of room r uses TEXTURE_SEED + 4 * r + w


def wall_texture_name(room: str, wall: int) -> str:
    """Name under which the texture of ``wall`` (0-3) of ``room`` is registered."""
    return f"four_colored_rooms_{room}_{wall + 1}"


def register_wall_textures() -> None:
    """Generate and upload the sixteen wall textures once per process."""
    for r, (room, (_, colours)) in enumerate(ROOMS.items()):
        for w, rgb in enumerate(colours):
            name = wall_texture_name(room, w)
            if not is_registered(name):
                register_texture(name, paper_texture(rgb, seed=TEXTURE_SEED + 4 * r + w))


def rect_outline(min_x: float, max_x: float, min_z: float, max_z: float) -> np.ndarray:
    """Corners in the order of Miniworld's ``add_rect_room`` (walls 1-4 as numbered above)."""
    return np.array([(max_x, max_z), (max_x, min_z), (min_x, min_z), (min_x, max_z)], float)


class FourColoredRooms(NavigationEnv, utils.EzPickle):
    """Four coloured rooms in a ring.

    Args:
        target: whether the red box is placed (False for data collection).
        max_episode_steps: episode limit, 250 in the paper.
        **kwargs: Miniworld options.
    """

    def __init__(self, target: bool = True, max_episode_steps: int = MAX_EPISODE_STEPS, **kwargs):
        self.target = bool(target)
        NavigationEnv.__init__(self, max_episode_steps=max_episode_steps, **kwargs)
        utils.EzPickle.__init__(self, target=target, max_episode_steps=max_episode_steps, **kwargs)

    def _gen_rooms(self):
        register_wall_textures()
        rooms = {}
        for name, (bounds, _) in ROOMS.items():
            room = PerWallTextureRoom(
                rect_outline(*bounds), wall_texs=[wall_texture_name(name, w) for w in range(4)]
            )
            self.rooms.append(room)
            rooms[name] = room

        for first, second, extent in OPENINGS:
            room_a = rooms[first]
            portals_before = [len(p) for p in room_a.portals]
            n_rooms = len(self.rooms)
            self.connect_rooms(room_a, rooms[second], max_y=OPENING_HEIGHT, **extent)
            if len(self.rooms) > n_rooms:  # Miniworld added a passage room between the two
                wall = next(i for i, p in enumerate(room_a.portals) if len(p) > portals_before[i])
                self.rooms[-1].wall_tex_name = room_a.wall_tex_names[wall]

    def _place_entities(self):
        self.box = self.place_anywhere(Box(color="red")) if self.target else None
        self.place_anywhere(self.agent)
