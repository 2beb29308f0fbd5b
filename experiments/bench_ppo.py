"""PPO training throughput (environment steps/s) with each features extractor, in one run.

    python -m experiments.bench_ppo --env MiniWorld-StarMazeArm-v0 --steps 2048 --repeats 3

Measures, on the same environment and with the paper's PPO settings: the bare environment
(random actions, no learning), PPO + NatureCNN, PPO + HSFAExtractor (features recomputed in
every epoch, as SB3 does for any extractor) and PPO on FeatureVecEnv (hSFA features computed
once per step, the fast path). Configurations take turns, ``--repeats`` times, and the median
rate of each is reported with the ratios the acceptance criteria name.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from agents import ImagePCA, make_ppo
from envs.collect import collect
from experiments.train import make_env
from torch_sfa import HSFA

__all__ = ["main"]

CONFIGS = ("bare", "naturecnn", "hsfa", "hsfa-fast", "pca", "pca-fast", "customcnn")


def _fitted_model(kind: str, path: Path | None, env_id: str, frames: int, seed: int) -> object:
    if path is not None and path.is_file():
        return str(path)
    print(f"no fitted {kind} model given: fitting one on {frames} random frames (bench only)")
    data, _ = collect(env_id, frames, seed, progress=False)
    x, starts = data["observations"], data["episode_starts"]
    c = x.shape[-1]
    if kind == "hsfa":
        return HSFA.paper(input_shape=(c, *x.shape[1:3])).fit(x, starts, progress=False)
    return ImagePCA((c, *x.shape[1:3])).fit(x)


def _bare_runner(env_id: str, n_envs: int, seed: int, subproc: bool) -> Callable[[int], float]:
    env = make_env(env_id, n_envs, seed=seed, subprocesses=subproc)
    env.reset()
    rng = np.random.default_rng(seed)

    def run(steps: int) -> float:
        start = time.perf_counter()
        for _ in range(steps // n_envs):
            env.step(rng.integers(env.action_space.n, size=n_envs))
        return steps // n_envs * n_envs / (time.perf_counter() - start)

    return run


def _ppo_runner(
    env_id: str, config: str, models: dict, n_envs: int, seed: int, device: str, subproc: bool
) -> Callable[[int], float]:
    extractor, _, fast = config.partition("-")
    ppo = make_ppo(
        make_env(env_id, n_envs, seed=seed, subprocesses=subproc),
        extractor,
        models.get(extractor),
        precompute_features=bool(fast),
        device=device,
        seed=seed,
    )
    ppo.learn(ppo.n_steps * n_envs)  # warm-up: first reset, allocations, one update

    def run(steps: int) -> float:
        start = time.perf_counter()
        ppo.learn(steps, reset_num_timesteps=False)
        return steps / (time.perf_counter() - start)

    return run


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.bench_ppo",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--env", default="MiniWorld-StarMazeArm-v0")
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS[:4]), choices=CONFIGS)
    parser.add_argument(
        "--hsfa",
        type=Path,
        default=Path("models/starmaze_hsfa.pt"),
        help="fitted hSFA (fitted on random frames if missing)",
    )
    parser.add_argument("--pca", type=Path, default=Path("models/starmaze_pca.pt"))
    parser.add_argument("--fit-frames", type=int, default=2000, help="frames for a stand-in fit")
    parser.add_argument("--steps", type=int, default=2048, help="environment steps per measurement")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--n-envs", type=int, default=1, help="environments (1 as in the paper)")
    parser.add_argument(
        "--vec-env",
        choices=("subproc", "dummy"),
        default="subproc",
        help="with several environments: SubprocVecEnv workers or DummyVecEnv (one process)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    return parser


def main(argv: Sequence[str] | None = None) -> dict[str, float]:
    args = build_parser().parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    kinds = {c.partition("-")[0] for c in args.configs} & {"hsfa", "pca"}
    models = {
        k: _fitted_model(k, getattr(args, k), args.env, args.fit_frames, args.seed)
        for k in sorted(kinds)
    }
    subproc = args.n_envs > 1 and args.vec_env == "subproc"
    runners = {
        c: _bare_runner(args.env, args.n_envs, args.seed, subproc)
        if c == "bare"
        else _ppo_runner(args.env, c, models, args.n_envs, args.seed, args.device, subproc)
        for c in args.configs
    }
    rates: dict[str, list[float]] = {c: [] for c in args.configs}
    for r in range(args.repeats):
        for config, run in runners.items():
            rates[config].append(run(args.steps))
            print(
                f"round {r + 1}/{args.repeats} {config:<10} {rates[config][-1]:7.1f} steps/s",
                file=sys.stderr,
            )
    median = {c: statistics.median(v) for c, v in rates.items()}

    cpu = platform.processor() or platform.machine()
    print(
        f"\n{args.env}, {args.n_envs} env(s) ({'SubprocVecEnv' if subproc else 'DummyVecEnv'}), "
        f"{args.steps} steps x {args.repeats} rounds, "
        f"torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, {cpu}, device {args.device}"
    )
    print("| configuration | env steps/s (median) | all rounds |")
    print("| --- | ---: | --- |")
    for c in args.configs:
        print(f"| {c} | {median[c]:.1f} | {', '.join(f'{v:.0f}' for v in rates[c])} |")
    ratios = {
        "hsfa / naturecnn": ("hsfa", "naturecnn"),
        "hsfa / bare": ("hsfa", "bare"),
        "hsfa-fast / bare": ("hsfa-fast", "bare"),
        "hsfa-fast / naturecnn": ("hsfa-fast", "naturecnn"),
    }
    for name, (a, b) in ratios.items():
        if a in median and b in median:
            print(f"{name}: {median[a] / median[b]:.2f}")
    return median


if __name__ == "__main__":
    main(sys.argv[1:])
