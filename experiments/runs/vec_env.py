"""The study's tasks as SB3 vector environments: monitored copies, in this process or in workers.

env = make_env("MiniWorld-StarMazeArm-v0", n_envs=16, seed=0, vec_env="workers")
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from agents import WorkerVecEnv

__all__ = ["VEC_ENVS", "make_env", "task_ids"]


def task_ids() -> list[str]:
    """The registered Miniworld gymnasium ids (importing :mod:`envs` registers the paper's)."""
    import envs  # noqa: F401

    return sorted(env_id for env_id in gym.registry if env_id.startswith("MiniWorld-"))


def _make_task(env_id: str, **kwargs: Any) -> gym.Env:
    import envs  # noqa: F401  (registers the ids, also inside subprocess workers)

    return gym.make(env_id, **kwargs)


VEC_ENVS = ("workers", "subproc", "dummy")


def make_env(
    env_id: str,
    n_envs: int = 1,
    seed: int = 0,
    monitor_dir: Path | None = None,
    append_monitor: bool = False,
    vec_env: str = "dummy",
    workers: int = 2,
    wrap: Callable[[VecEnv], VecEnv] | None = None,
) -> VecEnv:
    """``n_envs`` monitored copies of a task.

    Args:
        vec_env: "dummy" (all in this process), "workers" (:class:`agents.WorkerVecEnv`:
            ``workers`` processes, several environments each) or "subproc" (SB3's
            SubprocVecEnv, one process per environment).
        wrap: with "workers", a VecEnv wrapper applied inside each worker (e.g. a
            FeatureVecEnv); elsewhere applied around the whole VecEnv.
    """
    if vec_env not in VEC_ENVS:
        raise ValueError(f"unknown vec_env {vec_env!r}; choose one of {', '.join(VEC_ENVS)}")
    cls = {"workers": WorkerVecEnv, "subproc": SubprocVecEnv, "dummy": DummyVecEnv}[vec_env]
    kwargs: dict[str, Any] = dict(n_workers=workers, wrap=wrap) if vec_env == "workers" else {}
    env = make_vec_env(
        partial(_make_task, env_id),
        n_envs=n_envs,
        seed=seed,
        monitor_dir=None if monitor_dir is None else str(monitor_dir),
        monitor_kwargs=dict(override_existing=not append_monitor),
        vec_env_cls=cls,
        vec_env_kwargs=kwargs,
    )
    return env if wrap is None or vec_env == "workers" else wrap(env)
