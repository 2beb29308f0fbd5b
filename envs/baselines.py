"""Episode lengths of a uniformly random policy, beside the paper's "Random" row.

The paper reports the mean episode length of 100 random agents per task, with the minimum and
maximum in brackets. ::

    python -m envs.baselines [--episodes 100] [--seed 0] [--workers 1]

Episode ``i`` of every environment is reset with seed ``seed + i`` and its actions are drawn
from a generator derived from the same seed, so the table does not depend on ``--workers``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

# Paper, Table "results", row "Random": mean (min, max) episode length over 100 agents.
PAPER_RANDOM = {
    "MiniWorld-StarMazeArm-v0": (1134, 53, 1500),
    "MiniWorld-StarMazeRandom-v0": (1073, 1, 1500),
    "MiniWorld-WallGap-v0": (300, 300, 300),
    "MiniWorld-FourColoredRooms-v0": (231, 9, 250),
}


def random_episode_lengths(
    env_id: str, seeds: list[int], on_episode: Callable[[int], object] | None = None
) -> np.ndarray:
    """Run one random-policy episode per seed in ``env_id``; returns their lengths (int64).

    ``on_episode(1)`` is called after each episode (e.g. a tqdm bar's ``update``).
    """
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids in worker processes)
    from envs.collect import action_rng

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
            with ProcessPoolExecutor(workers, mp_context=ctx) as pool:
                futures = {
                    pool.submit(random_episode_lengths, env_id, chunk): j
                    for j, (env_id, chunk) in enumerate(jobs)
                }
                for future in as_completed(futures):
                    j = futures[future]
                    parts[j] = future.result()
                    bar.update(len(jobs[j][1]))
    return [
        Baseline(
            env_id,
            np.concatenate([parts[j] for j, (job_id, _) in enumerate(jobs) if job_id == env_id]),
        )
        for env_id in env_ids
    ]


def format_table(baselines: list[Baseline]) -> str:
    """A Markdown table: measured mean (min, max) beside the paper's random row."""
    lines = [
        "| environment | random policy, measured | paper, random |",
        "| --- | --- | --- |",
    ]
    for b in baselines:
        paper = PAPER_RANDOM.get(b.env_id)
        paper_text = f"{paper[0]} ({paper[1]}, {paper[2]})" if paper else "-"
        lines.append(f"| {b.env_id} | {b.summary()} | {paper_text} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m envs.baselines",
        description="Mean (min, max) episode length of a uniformly random policy on the "
        "paper's four tasks, beside the paper's random row.",
    )
    parser.add_argument("--episodes", type=int, default=100, help="episodes per environment")
    parser.add_argument("--seed", type=int, default=0, help="episode i uses seed + i")
    parser.add_argument("--workers", type=int, default=1, help="processes")
    parser.add_argument(
        "--env",
        action="append",
        dest="env_ids",
        metavar="ID",
        help="environment id (repeatable; default: the paper's four tasks)",
    )
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be positive, got {args.episodes}")
    if args.workers < 1:
        parser.error(f"--workers must be positive, got {args.workers}")
    if not 0 <= args.seed <= 2**32 - args.episodes:
        parser.error(f"--seed must be in 0 .. 2**32 - --episodes, got {args.seed}")
    env_ids = args.env_ids or list(PAPER_RANDOM)
    import gymnasium as gym

    import envs

    unknown = [i for i in env_ids if i not in gym.envs.registry]
    if unknown:
        parser.error(f"unknown environment(s) {unknown}; known: {', '.join(envs.ENV_IDS)}")
    print(f"random policy, {args.episodes} episodes per environment, seeds {args.seed}..")
    print(format_table(measure(env_ids, args.episodes, args.seed, args.workers)))


if __name__ == "__main__":
    main()
