"""Evaluation time: SB3's evaluate_policy in one environment against experiments.runs.episodes.

    python -m experiments.bench_eval runs/StarMazeArm_hsfa_s0 --episodes 100

One agent (a run folder or its model.zip; default: the run of ``make starmaze``), in one
process and one run: its ``--episodes`` episodes and a random policy's, each played the old
way (SB3's ``evaluate_policy`` stepping one environment in this process, which is what
experiments.evaluate did) and the new (``--n-envs`` environments in 2 worker processes, one
batch through the policy per step, episode i seeded by its index), and the random baseline
read back from its cache. Prints each one's wall time, episodes and environment steps per
second, and new / old. The two ways play different episodes (one seeded stream against one
seed per episode), so their means differ by sampling only.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.evaluation import evaluate_policy

from experiments.cli.interrupts import run_command
from experiments.cli.machine import cpu_model
from experiments.cli.options import positive_int
from experiments.registry import TASKS, run_name
from experiments.runs.episodes import evaluate, random_baseline
from experiments.runs.files import load_agent, resolve_agent
from experiments.runs.vec_env import make_env

__all__ = ["main"]

DEFAULT_RUN = Path("runs") / run_name(TASKS["StarMazeArm"].env_id, "hsfa", 0)


class _Uniform:
    """Uniformly random actions with SB3's ``predict`` signature (the old random baseline)."""

    def __init__(self, n_actions: int, seed: int) -> None:
        self.n_actions, self.rng = n_actions, np.random.default_rng(seed)

    def predict(self, observation: Any, *args: Any, **kwargs: Any) -> tuple[np.ndarray, None]:
        return self.rng.integers(self.n_actions, size=len(observation)), None


def _old(agent: Any, env_id: str, episodes: int, seed: int) -> np.ndarray:
    """Episode lengths the old way: SB3's evaluate_policy, one environment, one stream."""
    env = make_env(env_id, seed=seed)
    policy = agent if agent is not None else _Uniform(int(env.action_space.n), seed)
    try:
        _, lengths = evaluate_policy(
            policy,
            env,
            n_eval_episodes=episodes,
            deterministic=False,  # sampled actions, as experiments.evaluate by default
            return_episode_rewards=True,
            warn=False,
        )
    finally:
        env.close()
    return np.asarray(lengths)


def _timed(play: Callable[[], np.ndarray]) -> tuple[np.ndarray, float]:
    start = time.perf_counter()
    lengths = play()
    return lengths, time.perf_counter() - start


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.bench_eval",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("target", metavar="RUN_OR_MODEL", type=Path, nargs="?", default=DEFAULT_RUN)
    parser.add_argument("--episodes", type=positive_int, default=100)
    parser.add_argument("--n-envs", type=positive_int, default=16)
    parser.add_argument("--seed", type=int, default=1000)
    return parser


def main(argv: Sequence[str] | None = None) -> dict[str, float]:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        model_path, run = resolve_agent(args.target)
        env_id = run.read_settings()["env"]
        agent = load_agent(model_path, device="cpu")
    except (ValueError, FileNotFoundError) as err:
        parser.error(f"{err} (train one first: make starmaze)")
    if len(agent.observation_space.shape) == 1:
        parser.error(f"{model_path} acts on precomputed features: pass the run's model.zip")
    torch.set_num_threads(1)
    seeds = range(args.seed, args.seed + args.episodes)
    cache = tempfile.TemporaryDirectory()
    plays: dict[str, Callable[[], np.ndarray]] = {
        "agent, old": lambda: _old(agent, env_id, args.episodes, args.seed),
        "agent, new": lambda: evaluate(agent, env_id, seeds, args.n_envs).lengths,
        "random, old": lambda: _old(None, env_id, args.episodes, args.seed),
        "random, new": lambda: (
            random_baseline(env_id, args.seed, args.episodes, Path(cache.name), args.n_envs)[
                0
            ].lengths
        ),
        "random, cached": lambda: (
            random_baseline(env_id, args.seed, args.episodes, Path(cache.name), args.n_envs)[
                0
            ].lengths
        ),
    }
    times: dict[str, float] = {}
    print(f"{env_id}, {model_path}: {args.episodes} episodes, torch {torch.__version__}")
    print(f"CPU: {cpu_model()}; new: {args.n_envs} environments")
    print(f"| play | mean length | wall time | episodes/s | steps/s |\n| --- |{' ---: |' * 4}")
    for name, play in plays.items():
        lengths, times[name] = _timed(play)
        print(
            f"| {name} | {lengths.mean():.1f} | {times[name]:.1f} s | "
            f"{len(lengths) / times[name]:.2f} | {lengths.sum() / times[name]:.0f} |"
        )
    cache.cleanup()
    for who in ("agent", "random"):
        print(f"{who}: old / new wall time = {times[f'{who}, old'] / times[f'{who}, new']:.1f}x")
    old = times["agent, old"] + times["random, old"]
    new = times["agent, new"] + times["random, cached"]
    print(f"an evaluation with its random baseline: {old:.0f} s -> {new:.0f} s ({old / new:.1f}x)")
    return times


if __name__ == "__main__":
    run_command(main, "python -m experiments.bench_eval")
