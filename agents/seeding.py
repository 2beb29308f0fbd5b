"""Independent environment seeds for every run: no stream shared across runs or environments.

SB3's ``VecEnv.seed(s)`` seeds environment i with ``s + i``, so runs s and s + 1 share all but
one of their environments' streams. :func:`env_seeds` spawns them from
``np.random.SeedSequence`` instead, keyed by the run's seed, and by the step a resumed run
continues from, so that a resumed run's environments do not replay the first ones.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

__all__ = ["env_seeds", "seed_envs"]


def env_seeds(seed: int, n_envs: int, step: int = 0) -> list[int]:
    """``n_envs`` 32-bit seeds for the environments of run ``seed`` (at ``step``).

    Distinct runs, and distinct environments of a run, draw from independent children of
    ``SeedSequence(seed)`` (``SeedSequence((seed, step))`` for a session resumed at ``step``).
    """
    if seed < 0 or n_envs < 1 or step < 0:
        raise ValueError(
            f"expected seed >= 0, n_envs >= 1, step >= 0, got {seed}, {n_envs}, {step}"
        )
    root = np.random.SeedSequence(seed if step == 0 else (seed, step))
    return [int(child.generate_state(1)[0]) for child in root.spawn(n_envs)]


def seed_envs(env: VecEnv, seed: int, step: int = 0) -> list[int]:
    """Give each environment of ``env`` its :func:`env_seeds` seed for its next reset.

    Call it after the PPO is built (SB3 seeds the environments with ``seed + i`` then) and
    before ``learn``, whose first reset uses them. Returns the seeds.
    """
    base = env.unwrapped
    if not hasattr(base, "_seeds"):  # SB3 >= 2.2 keeps the next reset's seeds there
        raise RuntimeError(
            f"{type(base).__name__} has no per-environment seeds (_seeds): this "
            "stable-baselines3 version is not supported; install the tested one (pyproject.toml)"
        )
    seeds = env_seeds(seed, env.num_envs, step)
    base._seeds = list(seeds)
    return seeds
