"""The paper's gymnasium ids and what each builds: plain data, no Miniworld import (the
entry points are strings, imported when an environment is first made)."""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym

#: episode limits of the paper's layouts (truncation), as each layout's module uses them
MAX_EPISODE_STEPS = {"starmaze": 1500, "wallgap": 300, "fourcoloredrooms": 250}


@dataclass(frozen=True)
class EnvInfo:
    """One registered environment."""

    id: str
    entry_point: str
    kwargs: dict = field(default_factory=dict)
    max_episode_steps: int = 0
    has_target: bool = True


ENVS = (
    EnvInfo(
        "MiniWorld-StarMaze-v0",
        "envs.entry:StarMaze",
        {"target": None},
        MAX_EPISODE_STEPS["starmaze"],
        False,
    ),
    EnvInfo(
        "MiniWorld-StarMazeArm-v0",
        "envs.entry:StarMaze",
        {"target": "arm"},
        MAX_EPISODE_STEPS["starmaze"],
    ),
    EnvInfo(
        "MiniWorld-StarMazeRandom-v0",
        "envs.entry:StarMaze",
        {"target": "random"},
        MAX_EPISODE_STEPS["starmaze"],
    ),
    EnvInfo(
        "MiniWorld-WallGap-v0",
        "envs.entry:WallGap",
        {"target": True},
        MAX_EPISODE_STEPS["wallgap"],
    ),
    EnvInfo(
        "MiniWorld-WallGapEmpty-v0",
        "envs.entry:WallGap",
        {"target": False},
        MAX_EPISODE_STEPS["wallgap"],
        False,
    ),
    EnvInfo(
        "MiniWorld-FourColoredRooms-v0",
        "envs.entry:FourColoredRooms",
        {"target": True},
        MAX_EPISODE_STEPS["fourcoloredrooms"],
    ),
    EnvInfo(
        "MiniWorld-FourColoredRoomsEmpty-v0",
        "envs.entry:FourColoredRooms",
        {"target": False},
        MAX_EPISODE_STEPS["fourcoloredrooms"],
        False,
    ),
)
ENV_IDS = tuple(e.id for e in ENVS)


def register_envs() -> None:
    """Register every id in :data:`ENVS` with gymnasium.

    ``MiniWorld-WallGap-v0`` is also registered by PyPI ``miniworld`` with the same layout; it
    is replaced by this package's version (same layout, ground truth in ``info``), which
    ``MiniWorld-WallGapEmpty-v0`` shares.
    """
    for env in ENVS:
        gym.envs.registry.pop(env.id, None)  # replace silently instead of gymnasium's warning
        # no PassiveEnvChecker: after a reset it refused (a negative seed, say) it breaks every
        # later step of the environment; the environments check their own input
        gym.register(
            id=env.id,
            entry_point=env.entry_point,
            kwargs=dict(env.kwargs),
            disable_env_checker=True,
        )
