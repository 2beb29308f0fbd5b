"""Evaluate a trained agent beside a random policy: mean, min and max episode length.

    python -m experiments.evaluate runs/StarMazeArm_hsfa_s0 --episodes 100
    python -m experiments.evaluate path/to/model.zip --env MiniWorld-StarMazeArm-v0

RUN_OR_MODEL is a run directory of experiments.train (its latest saved model) or an SB3
zip; a zip outside a run directory needs --env. A run's model.zip acts on raw observations
whichever path trained it; a checkpoint of a --precompute-features run is given the run's
features. The agent samples its actions as in
training (the paper's numbers are training-time episode lengths); --deterministic takes the
most likely action instead. Both policies play the same sequence of start states.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv

from agents import FITTED_EXTRACTORS, FeatureVecEnv, saved_online_hsfa
from envs.base import ACTION_NAMES
from experiments.options import random_seed, torch_device
from experiments.registry import PAPER_TABLE, TASKS, short_name
from experiments.runs import RunFiles, load_agent, resolve_agent
from experiments.vec_env import make_env, task_ids
from torch_sfa.io import atomic_path

__all__ = ["ActionCounter", "RandomPolicy", "episode_lengths", "main"]


class RandomPolicy:
    """Uniformly random actions, with SB3's ``predict`` signature."""

    def __init__(self, env: VecEnv, seed: int = 0) -> None:
        self.action_space, self.n_envs = env.action_space, env.num_envs
        self.action_space.seed(seed)

    def predict(self, observation: Any, *args: Any, **kwargs: Any) -> tuple[np.ndarray, None]:
        return np.array([self.action_space.sample() for _ in range(self.n_envs)]), None


class ActionCounter:
    """A policy (anything with SB3's ``predict``) that counts the actions it chooses."""

    def __init__(self, policy: Any, n_actions: int) -> None:
        self.policy, self.counts = policy, np.zeros(n_actions, dtype=np.int64)

    def predict(self, observation: Any, *args: Any, **kwargs: Any) -> tuple[np.ndarray, Any]:
        actions, state = self.policy.predict(observation, *args, **kwargs)
        self.counts += np.bincount(np.ravel(actions), minlength=len(self.counts))
        return actions, state


def episode_lengths(
    policy: Any, env: VecEnv, episodes: int, deterministic: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Lengths of ``episodes`` complete episodes of ``policy`` (anything with SB3's predict),
    and how often it took each action, shape ``(env.action_space.n,)``: over those episodes'
    steps with one environment (with several, SB3's evaluate_policy also steps those that have
    played their share of the episodes)."""
    counter = ActionCounter(policy, int(env.action_space.n))
    _, lengths = evaluate_policy(
        counter,
        env,
        n_eval_episodes=episodes,
        deterministic=deterministic,
        return_episode_rewards=True,
        warn=False,
    )
    return np.asarray(lengths), counter.counts


def _resolve(target: Path, env_id: str | None) -> tuple[Path, dict[str, Any], RunFiles | None]:
    """The model zip, the run settings and the run (if any) that RUN_OR_MODEL names."""
    model, run = resolve_agent(target)
    settings = run.read_settings() if run.settings.is_file() else None
    if settings is None:
        if env_id is None:
            raise ValueError(f"{model} is not in a run directory: pass --env")
        settings, run = {"env": env_id, "precompute_features": False}, None
    elif env_id is not None:
        settings = {**settings, "env": env_id}
    return model, settings, run


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.evaluate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("target", metavar="RUN_OR_MODEL", type=Path)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--env", default=None, help="gymnasium id (default: the run's)")
    parser.add_argument(
        "--seed", type=random_seed, default=1000, help="seed of the evaluation episodes"
    )
    parser.add_argument("--deterministic", action="store_true", help="most likely actions")
    parser.add_argument("--no-random", action="store_true", help="skip the random baseline")
    parser.add_argument("--device", type=torch_device, default="auto")
    return parser


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be positive")
    try:
        model_path, settings, run = _resolve(args.target, args.env)
        if settings["env"] not in task_ids():
            raise ValueError(
                f"unknown env {settings['env']!r}; choose one of: {', '.join(task_ids())}"
            )
        agent = load_agent(model_path, device=args.device)
        agent_env: VecEnv = make_env(settings["env"], seed=args.seed)
        if len(agent.observation_space.shape) == 1:  # a checkpoint of a --precompute-features run
            if run is None:
                raise ValueError(
                    f"{model_path} acts on precomputed features: evaluate it through its run "
                    "directory, or evaluate the run's model.zip"
                )
            # an online hSFA's checkpoint acts on the features of the hSFA saved beside it
            online = settings["extractor"] == "hsfa-online"
            extractor = FITTED_EXTRACTORS["hsfa" if online else settings["extractor"]]
            if online:
                model = saved_online_hsfa(run.root, agent.num_timesteps)
            else:
                model = run.feature_model
            agent_env = FeatureVecEnv(agent_env, extractor, device=args.device, model=model)
    except (ValueError, FileNotFoundError) as err:
        parser.error(str(err))

    policy = "deterministic" if args.deterministic else "stochastic"
    print(f"{settings['env']}: {args.episodes} episodes per policy, seed {args.seed}, {model_path}")
    results = {"agent": episode_lengths(agent, agent_env, args.episodes, args.deterministic)}
    if not args.no_random:
        random_env = make_env(settings["env"], seed=args.seed)
        results["random"] = episode_lengths(
            RandomPolicy(random_env, args.seed), random_env, args.episodes, deterministic=False
        )
        random_env.close()
    agent_env.close()

    actions = "".join(f"{name:>13}" for name in ACTION_NAMES)
    print(f"{'policy':<22}{'mean':>8}{'min':>7}{'max':>7}   (episode length)   {actions}")
    names = {"agent": f"agent ({policy})", "random": "random"}
    summary: dict[str, Any] = {
        "env": settings["env"],
        "model": str(model_path),
        "episodes": args.episodes,
        "seed": args.seed,
        "policy": policy,
    }
    for key, (lengths, counts) in results.items():
        shares = counts / max(1, counts.sum())
        print(
            f"{names[key]:<22}{lengths.mean():8.1f}{lengths.min():7d}{lengths.max():7d}"
            f"{'':22}" + "".join(f"{x:13.1%}" for x in shares)
        )
        summary[key] = {
            "mean": float(lengths.mean()),
            "min": int(lengths.min()),
            "max": int(lengths.max()),
            "actions": dict(zip(ACTION_NAMES, np.round(shares, 4).tolist(), strict=True)),
            "lengths": lengths.tolist(),
        }
    if run is not None:
        with atomic_path(run.evaluation) as tmp:
            tmp.write_text(json.dumps(summary, indent=2) + "\n")
        verdict = run_verdict(run, settings["env"], summary["agent"]["mean"])
        if verdict:
            print(verdict)
    return summary


def run_verdict(run: RunFiles, env_id: str, evaluated: float) -> str:
    """Whether the run learned its task (its final training mean, by the task's thresholds),
    its evaluation beside the paper's hSFA cell, and for a run that did not learn, the command
    that says why; "" for a task outside the paper's table or a run without its curve."""
    task = TASKS.get(short_name(env_id))
    try:
        values = run.read_curve()["values"]
    except ValueError:
        values = []
    if task is None or not values:
        return ""
    verdict = task.verdict(values[-1])
    mean, low, high = PAPER_TABLE["hsfa"][task.name]
    line = (
        f"{verdict.upper()}: final training mean {values[-1]:.1f} (learned <= {task.learned_at:g}),"
        f" evaluation {evaluated:.1f}; the paper's hSFA: {mean:g} ({low:g} to {high:g})"
    )
    if verdict != "learned":
        line += (
            f"\nwhy not: python -m experiments.diagnose {run.root}"
            "\nwhat to try: another --seed, or the settings in docs/reliability.md"
        )
    return line


if __name__ == "__main__":
    main(sys.argv[1:])
