"""StarMaze: a pentagonal hub with five identical arms (paper, "Environments").

Miniworld's default textures throughout; the checkerboard floor, cut by the walls at different
angles, is the only cue that breaks the five-fold symmetry. The agent starts at a random
position in the hub. Its start heading is drawn uniformly from ``start_heading_range``, by
default [-pi/4, pi/4] as in the published code (heading 0 faces +x; the paper's text calls the
start heading "random": pass ``start_heading_range=(-math.pi, math.pi)`` for that).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from gymnasium import utils
from miniworld.entity import Box
from miniworld.math import Y_VEC, gen_rot_matrix

from envs.base import NavigationEnv
from envs.registration import MAX_EPISODE_STEPS as LIMITS

HUB_OUTLINE = np.array([(0, -2), (-1.9, -0.62), (-1.18, 1.62), (1.18, 1.62), (1.9, -0.62)])
FIRST_ARM_OUTLINE = np.array([(1.18, 1.62), (-1.18, 1.62), (-1.18, 6.62), (1.18, 6.62)])

# (rotation of the first arm about +y in degrees, x extent of its portal to the hub)
ARMS = (
    (0.0, (-1.18, 1.18)),
    (-72.0, (-1.9, -1.18)),
    (-144.0, (-1.9, 0.0)),
    (144.0, (0.0, 1.9)),
    (72.0, (1.18, 1.9)),
)

ARM_BOX_POS = np.array([5.5, 0.0, 1.9])  # StarMazeArm's target, at the end of the +72 deg arm
MAX_EPISODE_STEPS = LIMITS["starmaze"]

Target = Literal["arm", "random"]


def rotate_outline(outline: np.ndarray, degrees: float) -> np.ndarray:
    """Rotate (N, 2) (x, z) points about the y axis as Miniworld's ``gen_rot_matrix`` does."""
    points = np.insert(outline, 1, 0.0, axis=1)  # (N, 3) with y = 0
    rotated = points @ gen_rot_matrix(Y_VEC, math.radians(degrees))
    return rotated[:, [0, 2]]


class StarMaze(NavigationEnv, utils.EzPickle):
    """The five-armed star maze.

    Args:
        target: None (no box; data collection), ``"arm"`` (red box fixed at
            (5.5, 0, 1.9), the end of one arm) or ``"random"`` (box at a uniformly random
            free position, new each episode).
        start_heading_range: (low, high) of the uniform start heading, radians.
        max_episode_steps: episode limit, 1500 in the paper.
        **kwargs: Miniworld options (``obs_width``, ``render_mode``, ...).
    """

    def __init__(
        self,
        target: Target | None = None,
        start_heading_range: tuple[float, float] = (-math.pi / 4, math.pi / 4),
        max_episode_steps: int = MAX_EPISODE_STEPS,
        **kwargs,
    ):
        if target not in (None, "arm", "random"):
            raise ValueError(f"target must be None, 'arm' or 'random', got {target!r}")
        low, high = start_heading_range
        if not low <= high:
            raise ValueError(f"start_heading_range needs low <= high, got {start_heading_range}")
        self.target = target
        self.start_heading_range = (float(low), float(high))
        NavigationEnv.__init__(self, max_episode_steps=max_episode_steps, **kwargs)
        utils.EzPickle.__init__(
            self,
            target=target,
            start_heading_range=start_heading_range,
            max_episode_steps=max_episode_steps,
            **kwargs,
        )

    def _gen_rooms(self):
        hub = self.add_room(outline=HUB_OUTLINE)
        for degrees, (min_x, max_x) in ARMS:
            arm = self.add_room(outline=rotate_outline(FIRST_ARM_OUTLINE, degrees))
            self.connect_rooms(hub, arm, min_x=min_x, max_x=max_x)

    def _place_entities(self):
        hub = self.rooms[0]
        self.box = None
        if self.target == "arm":
            self.box = self.place_entity(Box(color="red"), pos=ARM_BOX_POS.copy(), dir=0.0)
        elif self.target == "random":
            self.box = self.place_anywhere(Box(color="red"))

        self.place_agent(room=hub, dir=self.random_heading(*self.start_heading_range))
