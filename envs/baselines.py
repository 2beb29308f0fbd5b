"""Episode lengths of a uniformly random policy.

::

    from envs.baselines import measure

    (baseline,) = measure(["MiniWorld-StarMazeArm-v0"], episodes=100, workers=2)
    baseline.lengths  # (100,) int64; baseline.summary() -> "mean (min, max)"

Episode ``i`` of every environment is reset with seed ``seed + i`` and its actions are drawn
from a generator derived from the same seed, so the lengths do not depend on ``workers``.
``python -m experiments.baselines`` prints them beside the paper's "Random" row.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm import tqdm


def random_episode_lengths(
    env_id: str, seeds: list[int], on_episode: Callable[[int], object] | None = None
) -> np.ndarray:
    """Run one random-policy episode per seed in ``env_id``; returns their lengths (int64).

    ``on_episode(1)`` is called after each episode (e.g. a tqdm bar's ``update``).
    """
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids in worker processes)
    from envs.walk import action_rng

    env = gym.make(env_id)
    lengths = []
    try:
        for seed in seeds:
            rng = action_rng(seed)
            env.reset(seed=seed)
            length, done = 0, False
            while not done:
                _, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
                length += 1
                done = terminated or truncated
            lengths.append(length)
            if on_episode is not None:
                on_episode(1)
    finally:
        env.close()
    return np.asarray(lengths, dtype=np.int64)


def _ignore_sigint() -> None:
    """In the workers: Ctrl-C is the parent's to handle (it ends them)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _job(job: tuple[int, tuple[str, list[int]]]) -> tuple[int, np.ndarray]:
    j, (env_id, seeds) = job
    return j, random_episode_lengths(env_id, seeds)


def _next_result(results: Any) -> Any:
    """The next of ``imap_unordered``'s results, waking every half second: a Ctrl-C may reach
    one of the pool's threads, and the main thread, asleep on the result, would only see it
    when the next result came."""
    while True:
        try:
            return results.next(timeout=0.5)
        except mp.TimeoutError:
            continue


@dataclass(frozen=True)
class Baseline:
    """Random-policy episode lengths of one environment."""

    env_id: str
    lengths: np.ndarray

    def summary(self) -> str:
        return f"{self.lengths.mean():.0f} ({self.lengths.min()}, {self.lengths.max()})"


def measure(
    env_ids: list[str], episodes: int = 100, seed: int = 0, workers: int = 1, progress: bool = True
) -> list[Baseline]:
    """Random-policy episode lengths for each id, ``episodes`` each, shown with a progress bar."""
    if episodes < 1:
        raise ValueError(f"episodes must be positive, got {episodes}")
    seeds = np.arange(seed, seed + episodes)
    # Small jobs keep the workers evenly busy and the progress bar moving.
    n_chunks = 1 if workers == 1 else min(episodes, max(workers, episodes // 10))
    chunks = [c.tolist() for c in np.array_split(seeds, n_chunks)]
    jobs = [(env_id, chunk) for env_id in env_ids for chunk in chunks]
    parts: dict[int, np.ndarray] = {}
    with tqdm(total=len(env_ids) * episodes, unit="episode", disable=not progress) as bar:
        if workers == 1:
            for j, (env_id, chunk) in enumerate(jobs):
                bar.set_description(env_id)
                parts[j] = random_episode_lengths(env_id, chunk, on_episode=bar.update)
        else:
            ctx = mp.get_context("spawn")  # fork: inherited GL contexts, unsafe on some drivers
            # Pool's exit terminates the workers: an interrupted parent does not wait for them
            with ctx.Pool(workers, initializer=_ignore_sigint) as pool:
                done = pool.imap_unordered(_job, list(enumerate(jobs)))
                for _ in jobs:
                    j, lengths = _next_result(done)
                    parts[j] = lengths
                    bar.update(len(jobs[j][1]))
    return [
        Baseline(
            env_id,
            np.concatenate([parts[j] for j, (job_id, _) in enumerate(jobs) if job_id == env_id]),
        )
        for env_id in env_ids
    ]
