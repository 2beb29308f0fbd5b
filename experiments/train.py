"""Train PPO with one of the paper's features extractors on a Miniworld task.

    python -m experiments.train --env MiniWorld-StarMazeArm-v0 --extractor hsfa \\
        --steps 1000000 --seed 0

Uses the paper's PPO settings (n_steps 128, learning rate 2.5e-4, entropy coefficient 0.01,
clip range 0.1, batch size 128, SB3 defaults otherwise). A run directory holds

    run.json          the run's settings (read by experiments.evaluate)
    checkpoint.zip    the latest checkpoint, written atomically every --checkpoint-every steps
    model.zip         the final model
    tb/               TensorBoard logs: episode length and reward, fps, losses
    monitor/          per-episode lengths and rewards (SB3 Monitor csv)
    feature_model.pt  with --precompute-features: the fitted model the features come from

--resume continues a run from its latest saved model: the step count and the TensorBoard
curves go on where the checkpoint left them.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv
from torch.utils.tensorboard import SummaryWriter

from agents import (
    ADAM_KWARGS,
    EXTRACTORS,
    FITTED_EXTRACTORS,
    PAPER_PPO_KWARGS,
    AtomicCheckpoint,
    FeatureVecEnv,
    ProgressBar,
    make_ppo,
)
from torch_sfa.io import atomic_path

__all__ = ["RunFiles", "default_model_path", "main", "make_env", "task_ids"]

DEFAULT_ENV = "MiniWorld-StarMazeArm-v0"


@dataclass(frozen=True)
class RunFiles:
    """The files of one training run."""

    root: Path

    @property
    def settings(self) -> Path:
        return self.root / "run.json"

    @property
    def checkpoint(self) -> Path:
        return self.root / "checkpoint.zip"

    @property
    def final(self) -> Path:
        return self.root / "model.zip"

    @property
    def tensorboard(self) -> Path:
        return self.root / "tb"

    @property
    def monitor(self) -> Path:
        return self.root / "monitor"

    @property
    def feature_model(self) -> Path:
        return self.root / "feature_model.pt"

    def latest_model(self) -> Path | None:
        """The most recently written of the final model and the checkpoint, or None.

        (After a run is extended with a larger --steps, its checkpoints are newer than the
        previous final model.)
        """
        saved = [p for p in (self.final, self.checkpoint) if p.is_file()]
        return max(saved, key=lambda p: p.stat().st_mtime_ns, default=None)

    def read_settings(self) -> dict[str, Any]:
        return json.loads(self.settings.read_text())

    def write_settings(self, settings: dict[str, Any]) -> None:
        with atomic_path(self.settings) as tmp:
            tmp.write_text(json.dumps(settings, indent=2) + "\n")


def task_ids() -> list[str]:
    """The registered Miniworld gymnasium ids (importing :mod:`envs` registers the paper's)."""
    import envs  # noqa: F401

    return sorted(env_id for env_id in gym.registry if env_id.startswith("MiniWorld-"))


def short_name(env_id: str) -> str:
    """ "MiniWorld-StarMazeArm-v0" -> "StarMazeArm"."""
    return re.sub(r"-v\d+$", "", env_id.removeprefix("MiniWorld-"))


def default_model_path(env_id: str, extractor: str) -> Path:
    """Where `make` keeps the fitted model of an env's layout: models/starmaze_hsfa.pt."""
    layout = re.sub(r"(Arm|Random|Empty)$", "", short_name(env_id)).lower()
    return Path("models") / f"{layout}_{extractor}.pt"


def _make_task(env_id: str, **kwargs: Any) -> gym.Env:
    import envs  # noqa: F401  (registers the ids, also inside subprocess workers)

    return gym.make(env_id, **kwargs)


def make_env(
    env_id: str,
    n_envs: int = 1,
    seed: int = 0,
    monitor_dir: Path | None = None,
    append_monitor: bool = False,
    subprocesses: bool | None = None,
) -> VecEnv:
    """``n_envs`` monitored copies of a task, by default in subprocesses when there are several."""
    if subprocesses is None:
        subprocesses = n_envs > 1
    return make_vec_env(
        partial(_make_task, env_id),
        n_envs=n_envs,
        seed=seed,
        monitor_dir=None if monitor_dir is None else str(monitor_dir),
        monitor_kwargs=dict(override_existing=not append_monitor),
        vec_env_cls=SubprocVecEnv if subprocesses else DummyVecEnv,
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.train",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--env", default=DEFAULT_ENV, help=f"gymnasium id (default {DEFAULT_ENV})")
    parser.add_argument(
        "--extractor", default="hsfa", choices=EXTRACTORS, help="features extractor"
    )
    parser.add_argument(
        "--model",
        type=Path,
        default=None,
        help="fitted hSFA/PCA file for hsfa/pca (default models/<layout>_<extractor>.pt)",
    )
    parser.add_argument("--steps", type=int, default=1_000_000, help="total environment steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-envs", type=int, default=1, help="parallel environments")
    parser.add_argument(
        "--vec-env",
        choices=("subproc", "dummy"),
        default="subproc",
        help="with several environments: SubprocVecEnv workers or DummyVecEnv (one process)",
    )
    parser.add_argument(
        "--run-dir", type=Path, default=None, help="default runs/<env>_<extractor>_s<seed>"
    )
    parser.add_argument("--checkpoint-every", type=int, default=50_000, help="steps")
    parser.add_argument("--resume", action="store_true", help="continue from the latest checkpoint")
    parser.add_argument(
        "--precompute-features",
        action="store_true",
        help="hsfa/pca: compute the frozen features once per step (fast path, MlpPolicy)",
    )
    parser.add_argument("--trainable", action="store_true", help="hsfa: train the hSFA too")
    parser.add_argument("--device", default="auto", help="torch device (auto: CUDA if available)")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--verbose", action="store_true", help="print SB3's training tables")
    return parser


def _check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    ids = task_ids()
    if args.env not in ids:
        parser.error(f"unknown env {args.env!r}; choose one of: {', '.join(ids)}")
    for name in ("steps", "n_envs", "checkpoint_every"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be positive")
    fitted = args.extractor in FITTED_EXTRACTORS
    if fitted and args.model is None:
        args.model = default_model_path(args.env, args.extractor)
    if fitted and not args.model.is_file() and not args.resume:
        parser.error(
            f"no fitted {args.extractor} model at {args.model}: fit one with "
            f"`python -m experiments.fit_{args.extractor} --data DATA.npz --out {args.model}` "
            f"(`make {args.model}` for StarMaze) or pass --model"
        )
    if not fitted and (args.model is not None or args.precompute_features or args.trainable):
        parser.error("--model, --precompute-features and --trainable are for hsfa/pca only")
    if args.n_envs == 1:
        args.vec_env = "dummy"  # one environment never needs a worker process
    if args.run_dir is None:
        args.run_dir = Path("runs") / f"{short_name(args.env)}_{args.extractor}_s{args.seed}"


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    return {
        "env": args.env,
        "extractor": args.extractor,
        "model": None if args.model is None else str(args.model),
        "precompute_features": args.precompute_features,
        "trainable": args.trainable,
        "seed": args.seed,
        "n_envs": args.n_envs,
        "ppo": PAPER_PPO_KWARGS,
        "optimizer": {"class": "Adam", **ADAM_KWARGS},
        "vec_env": args.vec_env,
    }


def _resume(args: argparse.Namespace, run: RunFiles, env: VecEnv) -> PPO:
    saved = run.read_settings()
    for key in ("env", "extractor", "precompute_features", "trainable"):
        if saved[key] != getattr(args, key):
            raise ValueError(
                f"{run.root} is a run with {key}={saved[key]!r}, not {getattr(args, key)!r}; "
                "resume it with its own settings or choose another --run-dir"
            )
    if saved["precompute_features"]:
        extractor = FITTED_EXTRACTORS[saved["extractor"]]
        env = FeatureVecEnv(env, extractor, device=args.device, model=run.feature_model)
    return PPO.load(run.latest_model(), env=env, device=args.device)


def _purge_logs_after(tb_dir: Path, step: int) -> None:
    """Make TensorBoard drop what an interrupted run logged after its checkpoint."""
    SummaryWriter(str(tb_dir), purge_step=step + 1).close()


def main(argv: Sequence[str] | None = None) -> RunFiles:
    parser = build_parser()
    args = parser.parse_args(argv)
    _check_args(parser, args)
    if args.threads:
        torch.set_num_threads(args.threads)
    run = RunFiles(args.run_dir)
    latest = run.latest_model()
    resuming = args.resume and latest is not None
    if latest is not None and not args.resume:
        parser.error(f"{run.root} already holds a run: pass --resume to continue it, or --run-dir")
    if args.resume and latest is None and args.model is not None and not args.model.is_file():
        parser.error(f"nothing to resume in {run.root}, and no fitted model at {args.model}")

    env = make_env(
        args.env,
        args.n_envs,
        args.seed,
        run.monitor,
        append_monitor=resuming,
        subprocesses=args.vec_env == "subproc",
    )
    try:
        if resuming:
            model = _resume(args, run, env)
            if model.num_timesteps >= args.steps:
                print(f"{run.root} has {model.num_timesteps} >= {args.steps} steps already")
                env.close()
                return run
            print(f"resuming {run.root} at step {model.num_timesteps}")
            _purge_logs_after(run.tensorboard, model.num_timesteps)
        else:
            model = make_ppo(
                env,
                args.extractor,
                args.model,
                precompute_features=args.precompute_features,
                trainable=args.trainable,
                device=args.device,
                seed=args.seed,
            )
            run.root.mkdir(parents=True, exist_ok=True)
            if args.precompute_features:
                with atomic_path(run.feature_model) as tmp:
                    shutil.copyfile(args.model, tmp)
            run.write_settings(_settings(args))
    except (ValueError, FileNotFoundError, TypeError) as err:
        env.close()
        parser.error(str(err))

    model.set_logger(
        configure(str(run.tensorboard), ["tensorboard"] + (["stdout"] if args.verbose else []))
    )
    callbacks = [AtomicCheckpoint(run.checkpoint, args.checkpoint_every)]
    if not args.no_progress:
        callbacks.append(ProgressBar())
    start, start_steps = time.perf_counter(), model.num_timesteps
    model.learn(
        total_timesteps=args.steps - model.num_timesteps,
        callback=callbacks,
        reset_num_timesteps=not resuming,
    )
    seconds = time.perf_counter() - start
    with atomic_path(run.final) as tmp:
        model.save(tmp)
    model.logger.close()
    env.close()

    lengths = [info["l"] for info in model.ep_info_buffer]
    print(
        f"trained {run.root} to {model.num_timesteps} steps in {seconds / 60:.1f} min "
        f"({(model.num_timesteps - start_steps) / seconds:.0f} steps/s on {model.device})"
    )
    if lengths:
        print(f"mean episode length over the last {len(lengths)} episodes: {np.mean(lengths):.1f}")
    print(f"final model: {run.final}")
    print(f"TensorBoard logs: {run.tensorboard}  (view: tensorboard --logdir {run.tensorboard})")
    return run


if __name__ == "__main__":
    main(sys.argv[1:])
