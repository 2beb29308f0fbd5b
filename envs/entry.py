"""The gymnasium entry points of the paper's environments.

:mod:`envs.base` comes first: it imports Miniworld, which opens its OpenGL context, with an
:class:`envs.OpenGLUnavailableError` naming the packages to install where that fails (the
layout modules import Miniworld themselves, which would fail with pyglet's own error).
"""

import envs.base  # noqa: F401  (first; see above)
from envs.four_colored_rooms import FourColoredRooms
from envs.starmaze import StarMaze
from envs.wallgap import WallGap

__all__ = ["FourColoredRooms", "StarMaze", "WallGap"]
