"""The paper's Miniworld environments, rendering headless by default.

Importing this package configures pyglet (EGL when there is no display, see
:mod:`envs.headless`), imports Miniworld and registers the gymnasium ids in
:data:`ENV_IDS`::

    import gymnasium as gym
    import envs

    env = gym.make("MiniWorld-StarMazeArm-v0")
    obs, info = env.reset(seed=0)  # obs: (60, 80, 3) uint8; info["pos"], info["heading"]
"""

from envs.headless import OpenGLUnavailableError, configure_pyglet, import_miniworld

HEADLESS = configure_pyglet()  # must precede every import of pyglet.gl / miniworld
import_miniworld()

# These import miniworld and pyglet.gl, hence after the set-up above.
from envs.registration import ENV_IDS, ENVS, register_envs  # noqa: E402
from envs.topview import floor_polygons, inside_layout, top_view  # noqa: E402

register_envs()

__all__ = [
    "ENVS",
    "ENV_IDS",
    "HEADLESS",
    "OpenGLUnavailableError",
    "floor_polygons",
    "inside_layout",
    "top_view",
]
