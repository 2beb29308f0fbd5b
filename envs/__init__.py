"""The paper's Miniworld environments, rendering headless by default.

Importing this package configures pyglet (EGL when there is no display, see
:mod:`envs.headless`) and registers the gymnasium ids in :data:`ENV_IDS`. Miniworld, and the
OpenGL context it opens, is imported when the first environment is made (or a top view
drawn), so reading a dataset (:mod:`envs.dataset`) needs no OpenGL::

    import gymnasium as gym
    import envs

    env = gym.make("MiniWorld-StarMazeArm-v0")
    obs, info = env.reset(seed=0)  # obs: (60, 80, 3) uint8; info["pos"], info["heading"]
"""

import warnings
from typing import Any

from envs.headless import OpenGLUnavailableError, configure_pyglet

HEADLESS = configure_pyglet()  # must precede every import of pyglet.gl / miniworld

from envs.registration import ENV_IDS, ENVS, register_envs  # noqa: E402

register_envs()
# Importing Miniworld (with the first environment) registers its own MiniWorld-WallGap-v0 over
# this package's, which envs.base then registers again: gymnasium's warning about the first
# override says nothing to a user
warnings.filterwarnings(
    "ignore", r".*Overriding environment MiniWorld-WallGap-v0 already in registry", UserWarning
)

_TOP_VIEWS = ("floor_polygons", "inside_layout", "room_index", "top_view")

__all__ = ["ENVS", "ENV_IDS", "HEADLESS", "OpenGLUnavailableError", "box_views", *_TOP_VIEWS]


def __getattr__(name: str) -> Any:
    if name in _TOP_VIEWS:  # they render, so they import Miniworld: on first use
        import envs.base  # noqa: F401  (Miniworld, with the clear error where OpenGL is missing)
        from envs import topview

        return getattr(topview, name)
    if name == "box_views":
        import envs.base  # noqa: F401
        from envs.boxes import box_views

        return box_views
    raise AttributeError(f"module 'envs' has no attribute {name!r}")
