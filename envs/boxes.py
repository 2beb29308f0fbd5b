"""Views of a task's red box, and the same views without it: what the box adds to a frame.

The fitted models see target-free frames only (their data come from the ``*Empty`` layouts),
so how far their features move when the box comes into view says whether an agent can see
it through them::

    with_box, without = envs.box_views("MiniWorld-WallGap-v0", views=200)   # (200, 60, 80, 3)
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

#: distance from the box (world units) the views are taken at
DISTANCE = (2.0, 4.0)  # nearer, the 0.8-high box leaves the bottom of the 60-degree view
#: largest angle (radians) between the view's direction and the box's
OFF_CENTRE = 0.35
#: poses tried per episode before the next one
TRIES = 50
#: episodes tried per view asked for before giving up
EPISODES_PER_VIEW = 20


def box_views(env_id: str, views: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``views`` observations of a task's box, and the same poses rendered without it.

    Each view comes from its own episode (reset with ``seed``, ``seed + 1``, ...): the agent is
    put at a random distance in :data:`DISTANCE` from the box, in the box's room (a convex
    room: nothing hides it), facing it to within :data:`OFF_CENTRE`.

    Returns:
        ``(with_box, without)``: two (views, H, W, 3) uint8 arrays.

    Raises:
        ValueError: ``views`` < 1, or ``env_id`` places no box (a target-free layout).
        RuntimeError: no free pose near the box in :data:`EPISODES_PER_VIEW` x ``views``
            episodes.
    """
    if views < 1:
        raise ValueError(f"views must be at least 1, got {views}")
    env = gym.make(env_id)
    try:
        world, rng = env.unwrapped, np.random.default_rng(seed)
        with_box, without = [], []
        episode = seed
        while len(with_box) < views:
            if episode - seed >= EPISODES_PER_VIEW * views:
                raise RuntimeError(
                    f"{env_id}: found {len(with_box)} of {views} free poses near the box in "
                    f"{episode - seed} episodes; its box may lie where the agent cannot stand"
                )
            env.reset(seed=episode)
            episode += 1
            if world.box is None:
                raise ValueError(
                    f"{env_id} places no box: pass a task with the red box, such as "
                    "MiniWorld-WallGap-v0 (not the target-free MiniWorld-WallGapEmpty-v0)"
                )
            if _face_the_box(world, rng):
                with_box.append(world.render_obs())
                world.entities.remove(world.box)
                without.append(world.render_obs())
                world.entities.append(world.box)
        return np.stack(with_box), np.stack(without)
    finally:
        env.close()


def _face_the_box(world: Any, rng: np.random.Generator) -> bool:
    """Put the agent in view of ``world.box``; False if :data:`TRIES` poses were all blocked."""
    box = world.box
    room = _room_of(world, box.pos)
    for _ in range(TRIES):
        distance, angle = rng.uniform(*DISTANCE), rng.uniform(0.0, 2 * math.pi)
        # Miniworld's heading: 0 looks along +x, pi/2 along -z
        pos = box.pos + distance * np.array([math.cos(angle), 0.0, -math.sin(angle)])
        if _room_of(world, pos) is room and not world.intersect(
            world.agent, pos, world.agent.radius
        ):
            world.agent.pos = pos
            world.agent.dir = angle + math.pi + rng.uniform(-OFF_CENTRE, OFF_CENTRE)
            return True
    return False


def _room_of(world: Any, pos: np.ndarray) -> Any:
    """The Miniworld room whose floor holds ``pos`` (None: none)."""
    return next((r for r in world.rooms if r.point_inside(pos)), None)
