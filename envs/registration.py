"""The paper's gymnasium ids and what each builds."""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym

from envs import four_colored_rooms, starmaze, wallgap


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
        "envs.starmaze:StarMaze",
        {"target": None},
        starmaze.MAX_EPISODE_STEPS,
        False,
    ),
    EnvInfo(
        "MiniWorld-StarMazeArm-v0",
        "envs.starmaze:StarMaze",
        {"target": "arm"},
        starmaze.MAX_EPISODE_STEPS,
    ),
    EnvInfo(
        "MiniWorld-StarMazeRandom-v0",
        "envs.starmaze:StarMaze",
        {"target": "random"},
        starmaze.MAX_EPISODE_STEPS,
    ),
    EnvInfo(
        "MiniWorld-WallGap-v0", "envs.wallgap:WallGap", {"target": True}, wallgap.MAX_EPISODE_STEPS
    ),
    EnvInfo(
        "MiniWorld-WallGapEmpty-v0",
        "envs.wallgap:WallGap",
        {"target": False},
        wallgap.MAX_EPISODE_STEPS,
        False,
    ),
    EnvInfo(
        "MiniWorld-FourColoredRooms-v0",
        "envs.four_colored_rooms:FourColoredRooms",
        {"target": True},
        four_colored_rooms.MAX_EPISODE_STEPS,
    ),
    EnvInfo(
        "MiniWorld-FourColoredRoomsEmpty-v0",
        "envs.four_colored_rooms:FourColoredRooms",
        {"target": False},
        four_colored_rooms.MAX_EPISODE_STEPS,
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
