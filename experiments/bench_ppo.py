"""PPO training throughput (environment steps/s): the default rollout against --paper-exact.

    python -m experiments.bench_ppo --env MiniWorld-StarMazeArm-v0 --steps 4096 --repeats 3

Measures, in one process and one run, each configuration under each rollout setup:

- setups: ``default`` (what ``experiments.train`` does: 16 environments x 8 steps in 2 worker
  processes) and ``paper-exact`` (one environment x 128 steps in this process);
- configurations: ``bare`` (the same monitored environments, random actions, no learning),
  ``hsfa-fast`` (the hSFA fast path of ``--precompute-features``: features once per step, in
  the workers where there are workers), ``naturecnn``, and on request ``hsfa`` (the extractor
  inside the policy), ``pca``, ``pca-fast`` and ``customcnn``.

Every pair keeps the paper's update schedule (128 fresh steps per update, 10 epochs of one
minibatch of 128). Pairs take turns, ``--repeats`` times, after a one-update warm-up; the
median rate of each is printed with the ratios default / paper-exact and against the bare
environment.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.vec_env import VecEnv

from agents import RECIPES, Rollout, make_ppo
from envs.walk import collect
from experiments.cli.interrupts import run_command
from experiments.cli.machine import cpu_model
from experiments.cli.options import torch_device
from experiments.registry import TASKS, default_model_path
from experiments.runs.vec_env import make_env

__all__ = ["SETUPS", "main"]

CONFIGS = ("bare", "hsfa-fast", "naturecnn", "hsfa", "pca", "pca-fast", "customcnn")
SETUPS: dict[str, Rollout] = {"default": Rollout(), "paper-exact": Rollout.paper_exact()}


def _fitted_model(kind: str, path: Path, env_id: str, frames: int, seed: int, tmp: Path) -> Path:
    if path.is_file():
        return path
    print(f"no fitted {kind} model at {path}: fitting one on {frames} random frames (bench only)")
    data, _ = collect(env_id, frames, seed, progress=False)
    model = RECIPES[kind].fit_model(data["observations"], data["episode_starts"])
    model.save(tmp / f"{kind}.pt")
    return tmp / f"{kind}.pt"


def _env(env_id: str, rollout: Rollout, seed: int, wrap: Callable | None = None) -> VecEnv:
    return make_env(
        env_id,
        rollout.n_envs,
        seed=seed,
        vec_env="workers" if rollout.workers else "dummy",
        workers=rollout.workers,
        wrap=wrap,
    )


def _bare_runner(env: VecEnv, seed: int) -> Callable[[int], float]:
    env.reset()
    rng = np.random.default_rng(seed)

    def run(steps: int) -> float:
        start = time.perf_counter()
        for _ in range(steps // env.num_envs):
            env.step(rng.integers(env.action_space.n, size=env.num_envs))
        return steps // env.num_envs * env.num_envs / (time.perf_counter() - start)

    return run


def _ppo_runner(
    env_id: str, config: str, rollout: Rollout, models: dict, seed: int, device: str
) -> tuple[Callable[[int], float], VecEnv]:
    extractor, _, fast = config.partition("-")
    recipe = RECIPES[extractor]
    values = {"model": str(models[extractor])} if recipe.fitted else {}
    if fast:
        values["precompute_features"] = True
    options = recipe.options(**values)
    wrap = recipe.feature_wrap(options, "cpu" if rollout.workers else device)
    env = _env(env_id, rollout, seed, wrap)
    ppo = make_ppo(env, recipe, device=device, seed=seed, **options.as_kwargs())
    ppo.learn(ppo.n_steps * ppo.n_envs)  # warm-up: first reset, allocations, one update

    def run(steps: int) -> float:
        start = time.perf_counter()
        ppo.learn(steps, reset_num_timesteps=False)
        return steps / (time.perf_counter() - start)

    return run, env


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.bench_ppo",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--env", default=TASKS["StarMazeArm"].env_id)
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS[:3]), choices=CONFIGS)
    parser.add_argument("--setups", nargs="+", default=list(SETUPS), choices=list(SETUPS))
    parser.add_argument(
        "--hsfa",
        type=Path,
        default=default_model_path(TASKS["StarMazeArm"].env_id, "hsfa"),
        help="fitted hSFA (a stand-in is fitted on random frames if missing)",
    )
    parser.add_argument(
        "--pca", type=Path, default=default_model_path(TASKS["StarMazeArm"].env_id, "pca")
    )
    parser.add_argument("--fit-frames", type=int, default=2000, help="frames for a stand-in fit")
    parser.add_argument("--steps", type=int, default=4096, help="environment steps per measurement")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", type=torch_device, default="auto")
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch CPU threads of this process (default: what experiments.train uses for "
        "each pair: 1 when worker processes compute the features, torch's default otherwise)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> dict[tuple[str, str], float]:
    parser = build_parser()
    args = parser.parse_args(argv)
    for name in ("steps", "repeats", "fit_frames", "threads"):
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1, got {value}")
    if args.steps % Rollout().n_envs:
        parser.error(f"--steps must be a multiple of {Rollout().n_envs}, got {args.steps}")
    torch_default = torch.get_num_threads()

    def threads(setup: str, config: str) -> int:
        """What experiments.train uses for this pair, unless --threads says otherwise."""
        precomputed = config.endswith("-fast")
        return args.threads or SETUPS[setup].training_threads(precomputed) or torch_default

    tmp = tempfile.TemporaryDirectory()
    kinds = {
        k for k in (c.partition("-")[0] for c in args.configs) if k in RECIPES and RECIPES[k].fitted
    }
    models = {
        k: _fitted_model(k, getattr(args, k), args.env, args.fit_frames, args.seed, Path(tmp.name))
        for k in sorted(kinds)
    }
    runners: dict[tuple[str, str], Callable[[int], float]] = {}
    envs: list[VecEnv] = []
    for setup in args.setups:
        rollout = SETUPS[setup]
        for config in args.configs:
            if config == "bare":
                env = _env(args.env, rollout, args.seed)
                run = _bare_runner(env, args.seed)
            else:
                run, env = _ppo_runner(args.env, config, rollout, models, args.seed, args.device)
            runners[setup, config] = run
            envs.append(env)
    rates: dict[tuple[str, str], list[float]] = {key: [] for key in runners}
    for r in range(args.repeats):
        for key, run in runners.items():
            torch.set_num_threads(threads(*key))
            rates[key].append(run(args.steps))
            setup, config = key
            line = f"round {r + 1}/{args.repeats} {setup:<12}{config:<11}{rates[key][-1]:7.1f}"
            print(f"{line} steps/s", file=sys.stderr)
    for env in envs:
        env.close()
    tmp.cleanup()
    median = {key: statistics.median(v) for key, v in rates.items()}

    cpu = cpu_model()
    print(
        f"\n{args.env}, {args.steps} steps x {args.repeats} rounds, torch {torch.__version__}, "
        f"{cpu}, device {args.device}"
    )
    names = {s: SETUPS[s].describe() for s in args.setups}
    print("| configuration | " + " | ".join(f"{s} ({names[s]})" for s in args.setups) + " |")
    print("| --- |" + " ---: |" * len(args.setups))
    for config in args.configs:
        cells = [
            f"{median[s, config]:.0f} ({', '.join(f'{v:.0f}' for v in rates[s, config])}; "
            f"{threads(s, config)} thread{'s' * (threads(s, config) > 1)})"
            for s in args.setups
        ]
        print(f"| {config} | " + " | ".join(cells) + " |")
    if {"default", "paper-exact"} <= set(args.setups):
        for config in args.configs:
            ratio = median["default", config] / median["paper-exact", config]
            print(f"{config}: default / paper-exact = {ratio:.2f}")
    if "bare" in args.configs:
        for setup in args.setups:
            for config in args.configs:
                if config != "bare":
                    ratio = median[setup, config] / median[setup, "bare"]
                    print(f"{config} / bare ({setup}) = {ratio:.2f}")
    return median


if __name__ == "__main__":
    run_command(main, "python -m experiments.bench_ppo")
