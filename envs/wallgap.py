"""WallGap: two identical outdoor rooms joined by a gap (paper, "Environments").

The layout is upstream Miniworld's ``WallGap``: brick walls, asphalt floor, no ceiling, and a
30-unit-high building at (30, 0, 30) as the only cue telling the rooms apart. The agent starts
at a random position in the upper room (z > 0) with a random heading; the box, when present,
lies at a random position in the lower room.
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import utils
from miniworld.entity import Box, MeshEnt

from envs.base import NavigationEnv
from envs.registration import MAX_EPISODE_STEPS as LIMITS

UPPER_ROOM = {"min_x": -7, "max_x": 7, "min_z": 0.5, "max_z": 8}
LOWER_ROOM = {"min_x": -7, "max_x": 7, "min_z": -8, "max_z": -0.5}
GAP_X = (-1.5, 1.5)
ROOM_STYLE = {"wall_tex": "brick_wall", "floor_tex": "asphalt", "no_ceiling": True}
MAX_EPISODE_STEPS = LIMITS["wallgap"]


class WallGap(NavigationEnv, utils.EzPickle):
    """Two rooms and a gap.

    Args:
        target: whether the red box is placed (False for data collection).
        max_episode_steps: episode limit, 300 in the paper.
        **kwargs: Miniworld options.
    """

    def __init__(self, target: bool = True, max_episode_steps: int = MAX_EPISODE_STEPS, **kwargs):
        self.target = bool(target)
        NavigationEnv.__init__(self, max_episode_steps=max_episode_steps, **kwargs)
        utils.EzPickle.__init__(self, target=target, max_episode_steps=max_episode_steps, **kwargs)

    def _gen_rooms(self):
        upper = self.add_rect_room(**UPPER_ROOM, **ROOM_STYLE)
        lower = self.add_rect_room(**LOWER_ROOM, **ROOM_STYLE)
        self.connect_rooms(upper, lower, min_x=GAP_X[0], max_x=GAP_X[1])

    def _place_entities(self):
        upper, lower = self.rooms[:2]  # (a third, the passage through the gap, follows)

        self.box = self.place_entity(Box(color="red"), room=lower) if self.target else None
        self.place_entity(
            MeshEnt(mesh_name="building", height=30), pos=np.array([30, 0, 30]), dir=-math.pi
        )
        self.place_agent(room=upper)
