"""Evaluation episodes played by several environments at once, each seeded by its index.

Episode ``i`` of an evaluation with seed ``s`` resets its environment with seed ``s + i`` and
draws its actions from ``envs.collect.action_rng(s + i)``, as the random baseline of
:mod:`envs.baselines` does. Environment ``j`` of ``n`` plays episodes ``j, j + n, j + 2n, ...``
and the observations of all ``n`` go through the policy as one batch. An episode's length so
depends on its seed and the policy only: the lengths, and their mean, are the same whatever
``n`` is. ::

    env = episode_env("MiniWorld-StarMazeArm-v0", seeds=range(1000, 1100), n_envs=16)
    lengths, counts = play_episodes(agent, env, range(1000, 1100))

The random policy's lengths for an (environment, seeds) pair never change, so
:func:`random_baseline` keeps them in a small file per pair and reads them back.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from tqdm import tqdm

from agents import WorkerVecEnv
from envs.collect import action_rng
from torch_sfa.io import atomic_path

__all__ = [
    "EpisodeSeeds",
    "Episodes",
    "episode_env",
    "play_episodes",
    "random_baseline",
]


class EpisodeSeeds(gym.Wrapper):
    """Resets ``env`` with the next of ``seeds``; once they are used up, without a seed
    (episodes that nobody counts, played while other environments finish theirs)."""

    def __init__(self, env: gym.Env, seeds: Sequence[int]) -> None:
        super().__init__(env)
        self._seeds = [int(s) for s in seeds]

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> Any:
        seed = self._seeds.pop(0) if self._seeds else None
        return self.env.reset(seed=seed, options=options)


def _seeded_task(
    env_id: str, seeds: Sequence[int], wrap_task: Callable[[gym.Env], gym.Env] | None
) -> gym.Env:
    import envs  # noqa: F401  (registers the ids, also inside the workers)

    env = EpisodeSeeds(gym.make(env_id), seeds)
    return env if wrap_task is None else wrap_task(env)


def episode_env(
    env_id: str,
    seeds: Sequence[int],
    n_envs: int = 16,
    workers: int = 2,
    wrap: Callable[[VecEnv], VecEnv] | None = None,
    wrap_task: Callable[[gym.Env], gym.Env] | None = None,
) -> VecEnv:
    """``n_envs`` copies of a task, copy ``j`` playing the episodes of ``seeds[j::n_envs]``.

    Args:
        workers: processes that step them (:class:`agents.WorkerVecEnv`); 0 steps them in
            this process.
        wrap: a VecEnv wrapper (e.g. a FeatureVecEnv), applied inside each worker.
        wrap_task: a gymnasium wrapper around each copy (e.g. a recorder).
    """
    if n_envs < 1:
        raise ValueError(f"n_envs must be at least 1, got {n_envs}")
    n_envs = min(n_envs, len(seeds))
    fns = [partial(_seeded_task, env_id, list(seeds[j::n_envs]), wrap_task) for j in range(n_envs)]
    if workers == 0:
        env: VecEnv = DummyVecEnv(fns)
        return env if wrap is None else wrap(env)
    return WorkerVecEnv(fns, n_workers=min(workers, n_envs), wrap=wrap)


def _probabilities(agent: Any, observations: Any) -> np.ndarray:
    """The agent's action probabilities, shape (n_envs, n_actions)."""
    tensor, _ = agent.policy.obs_to_tensor(observations)
    with torch.no_grad():
        probs = agent.policy.get_distribution(tensor).distribution.probs
    return probs.double().cpu().numpy()


def _act(rng: np.random.Generator, probs: np.ndarray, deterministic: bool) -> int:
    """An action drawn from ``probs`` (n_actions,) by inverse CDF, or the most likely one."""
    if deterministic:
        return int(probs.argmax())
    return int(min(np.searchsorted(np.cumsum(probs), rng.random(), side="right"), len(probs) - 1))


def play_episodes(
    agent: Any,
    env: VecEnv,
    seeds: Sequence[int],
    deterministic: bool = False,
    progress: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Play the episodes of ``seeds`` in ``env`` (from :func:`episode_env` with the same seeds).

    Args:
        agent: an SB3 agent with a categorical policy, or None for uniformly random actions.
        deterministic: take each step's most likely action instead of sampling it.

    Returns:
        The episodes' lengths, shape (len(seeds),), in the order of ``seeds``, and how often
        each action was taken over their steps, shape (n_actions,).
    """
    n, n_actions, total = env.num_envs, int(env.action_space.n), len(seeds)
    episode = np.arange(n)  # the episode that each environment plays
    rngs = [action_rng(int(seeds[i])) for i in episode]
    lengths, steps = np.zeros(total, np.int64), np.zeros(n, np.int64)
    finished = 0
    counts = np.zeros(n_actions, np.int64)
    observations = env.reset()
    with tqdm(total=total, unit="episode", disable=not progress, leave=False) as bar:
        while finished < total:
            active = episode < total
            if agent is None:  # drawn as envs.baselines draws them
                actions = np.array([rng.integers(n_actions) for rng in rngs])
            else:
                probs = _probabilities(agent, observations)
                actions = np.array(
                    [_act(r, p, deterministic) for r, p in zip(rngs, probs, strict=True)]
                )
            counts += np.bincount(actions[active], minlength=n_actions)
            observations, _, dones, _ = env.step(actions)
            steps += 1
            for j in np.flatnonzero(dones & active):
                lengths[episode[j]] = steps[j]
                finished += 1
                episode[j] += n
                if episode[j] < total:
                    rngs[j] = action_rng(int(seeds[episode[j]]))
                bar.update()
            steps[dones] = 0
    return lengths, counts


@dataclass(frozen=True)
class Episodes:
    """Episode lengths of one policy with the share of each action it took."""

    lengths: np.ndarray
    counts: np.ndarray

    def summary(self, action_names: Sequence[str]) -> dict[str, Any]:
        """evaluation.json's entry: mean, min, max, action shares and the lengths."""
        shares = self.counts / max(1, int(self.counts.sum()))
        return {
            "mean": float(self.lengths.mean()),
            "min": int(self.lengths.min()),
            "max": int(self.lengths.max()),
            "actions": dict(zip(action_names, np.round(shares, 4).tolist(), strict=True)),
            "lengths": self.lengths.tolist(),
        }


def _envs_version() -> str:
    """A digest of the environments' source: a cached baseline of other code is not reused."""
    import envs

    digest = hashlib.sha256()
    for path in sorted(Path(envs.__file__).parent.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:12]


def random_baseline(
    env_id: str, seed: int, episodes: int, cache: Path | None, n_envs: int = 16
) -> tuple[Episodes, Path | None]:
    """The random policy's episodes ``seed .. seed + episodes - 1`` of ``env_id``, and the
    file they were read from or saved to (``cache``, a folder; None: computed, not kept).

    A cached file counts only for the same environment id, seeds and environment source; a
    damaged one is recomputed and replaced.
    """
    version = _envs_version()
    path = None
    if cache is not None:
        path = cache / f"{env_id}_seed{seed}_{episodes}episodes_{version}.json"
        try:
            saved = json.loads(path.read_text())
            if saved["env"] == env_id and saved["envs_version"] == version:
                return Episodes(np.asarray(saved["lengths"]), np.asarray(saved["counts"])), path
        except (FileNotFoundError, ValueError, KeyError, TypeError):
            pass
    seeds = range(seed, seed + episodes)
    env = episode_env(env_id, seeds, n_envs)
    try:
        result = Episodes(*play_episodes(None, env, seeds))
    finally:
        env.close()
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        record = {"env": env_id, "seed": seed, "episodes": episodes, "envs_version": version}
        record |= {k: v.tolist() for k, v in asdict(result).items()}
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(record) + "\n")
    return result, path
