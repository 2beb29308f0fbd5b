"""Train PPO with one of the paper's features extractors on a Miniworld task.

    python -m experiments.train --env MiniWorld-StarMazeArm-v0 --extractor hsfa \\
        --steps 1000000 --seed 0

Uses the paper's PPO settings and update schedule: every update sees 128 fresh environment
steps, 10 epochs of minibatches of 128, learning rate 2.5e-4, clip range 0.1, SB3's defaults
otherwise (gamma 0.99, GAE lambda 0.95). By default the 128 steps come from 16 environments
x 8 steps, stepped by 2 worker processes that render at the same time (with
--precompute-features they compute the frozen features too), the advantages are not
normalised and the entropy coefficient is 0.003 (--advantage-norm, --ent-coef;
docs/reliability.md); --paper-exact is the paper's literal setting, one environment x 128
steps in this process, with SB3's normalisation and 0.01. A run directory holds

    run.json          the run's settings (read by experiments.evaluate)
    checkpoint.zip    the training state, written atomically every --checkpoint-every steps
                      and at the end
    model.zip         the final agent: PPO.load("model.zip") acts on raw image observations
                      (with --precompute-features too: a CnnPolicy carrying the fitted model)
    tb/               TensorBoard logs: episode length and reward, fps, losses
    curve.json        the episode-length curve and the step count, written at the end: what
                      experiments.report needs when the agent and logs are not kept
    monitor/          per-episode lengths and rewards (SB3 Monitor csv); --resume appends,
                      so a run killed after its last checkpoint keeps the episodes it then
                      plays again (tb/ and curve.json count each step once)
    feature_model.pt  with --precompute-features: the fitted model the features come from,
                      its SHA-256 in run.json (resume, evaluate, analyze and diagnose refuse
                      another file); hsfa-online: the last online hSFA
    online.json, online_hsfa.pt, online_window.npz
                      hsfa-online: the online hSFA's state at the last checkpoint (the
                      window only while fits remain)

--extractor hsfa-online needs no data or model file: an hSFA is fitted on the agent's own
frames after the steps of --refit-at (agents.OnlineHSFAVecEnv); --extractor naturecnn-slow
trains NatureCNN with PPO plus --slowness-coef x a slowness loss (agents.SlownessPPO).

--algo recurrent-ppo trains sb3-contrib's RecurrentPPO with the same settings: its policy
puts an LSTM (256 units) between the features and the heads, a CnnLstmPolicy with the
extractor or an MlpLstmPolicy on --precompute-features; run.json records the algorithm, and
evaluate, analyze and report load and step the agent by it (docs/agents.md).

The command line of :func:`experiments.runs.training.train` (a script passes the same settings
as a ``TrainConfig``). --resume continues a run from its checkpoint: the step count and the
TensorBoard curves go on where the checkpoint left them. Ctrl-C or SIGTERM stops a run after
the environment step under way and checkpoints it there (a second one stops at once); a
stopped run, or one whose environment worker died, says so, with the step of its checkpoint
and the command that continues it. A run stopped that way exits with status 75
(``os.EX_TEMPFAIL``: try again).
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents import (
    ALGORITHMS,
    DEFAULT_ALGORITHM,
    DEFAULT_REFITS,
    DEFAULT_SLOWNESS_COEF,
    DEFAULT_SLOWNESS_HEAD,
    DEFAULT_WINDOW,
    MULTI_ENV_PPO_KWARGS,
    PAPER_PPO_KWARGS,
    RECIPES,
    Rollout,
)
from experiments.cli.interrupts import run_command
from experiments.cli.options import (
    non_negative_float,
    non_negative_int,
    output_folder,
    positive_float,
    positive_int,
    random_seed,
    torch_device,
)
from experiments.registry import EXTRACTORS, TASKS, recipe
from experiments.runs.files import RunFiles
from experiments.runs.training import TrainConfig, TrainingError, TrainingStopped, train
from experiments.runs.vec_env import VEC_ENVS

__all__ = ["main"]

DEFAULT_ENV = TASKS["StarMazeArm"].env_id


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
        "--algo",
        default=DEFAULT_ALGORITHM,
        choices=ALGORITHMS,
        help="ppo (SB3's PPO, the paper's; default) or recurrent-ppo (sb3-contrib's "
        "RecurrentPPO, an LSTM policy with the same PPO settings; a resumed run needs its own)",
    )
    parser.add_argument(
        "--steps",
        type=positive_int,
        default=TASKS["StarMazeArm"].paper_steps,
        help=f"total environment steps (default: {TASKS['StarMazeArm'].paper_steps:,}, the "
        "paper's for StarMazeArm)",
    )
    parser.add_argument("--seed", type=random_seed, default=0)
    parser.add_argument(
        "--run-dir",
        type=output_folder,
        default=None,
        help="default runs/<env>_<extractor>_s<seed>",
    )
    parser.add_argument("--checkpoint-every", type=positive_int, default=50_000, help="steps")
    parser.add_argument("--resume", action="store_true", help="continue from the latest checkpoint")
    parser.add_argument(
        "--device", type=torch_device, default="auto", help="torch device (auto: CUDA if available)"
    )
    parser.add_argument(
        "--threads",
        type=positive_int,
        default=None,
        help="torch CPU threads of this process (default: 1 when worker processes compute "
        "the features, torch's default otherwise)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--verbose", action="store_true", help="print SB3's training tables")
    _add_rollout_arguments(parser.add_argument_group("rollout"))
    _add_ppo_arguments(parser.add_argument_group("PPO (the paper's settings by default)"))
    _add_extractor_arguments(parser.add_argument_group("extractor options (each for its kinds)"))
    return parser


def _add_rollout_arguments(group: argparse._ArgumentGroup) -> None:
    default = Rollout()
    group.add_argument(
        "--n-envs",
        type=int,
        default=None,
        help=f"parallel environments, a divisor of the 128-step rollout (default {default.n_envs}:"
        f" {default.n_envs} x {default.n_steps} steps per update)",
    )
    group.add_argument(
        "--paper-exact",
        action="store_true",
        help="the paper's literal setting: one environment x 128 steps, in this process",
    )
    group.add_argument(
        "--vec-env",
        choices=VEC_ENVS,
        default="workers",
        help="with several environments: --workers processes with several environments each "
        "(default), SB3's SubprocVecEnv (a process per environment) or DummyVecEnv (one process)",
    )
    group.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help=f"processes that render (and compute frozen features) with --vec-env workers "
        f"(default {default.workers})",
    )


def _add_ppo_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument(
        "--ent-coef",
        type=non_negative_float,
        default=None,
        help=f"PPO's entropy coefficient (default {MULTI_ENV_PPO_KWARGS['ent_coef']}, "
        f"{PAPER_PPO_KWARGS['ent_coef']} with --paper-exact as in the paper; a resumed run keeps "
        "its own; docs/reliability.md)",
    )
    group.add_argument(
        "--advantage-floor",
        type=positive_float,
        default=None,
        help="normalise each rollout's advantages by max(std, this) instead of SB3's "
        "per-minibatch std (agents.FlooredAdvantageBuffer); default: SB3's",
    )
    group.add_argument(
        "--zero-value-head",
        action="store_true",
        help="start the value head at zero: no advantage, so no policy change but the entropy "
        "bonus's, before the first reward",
    )
    group.add_argument(
        "--advantage-norm",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="normalise the advantages of each minibatch, as SB3 does (default: off, on with "
        "--paper-exact; a resumed run keeps its own; docs/reliability.md)",
    )


def _add_extractor_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument(
        "--model",
        type=Path,
        default=None,
        help="fitted hSFA/PCA file for hsfa/pca (default models/<layout>_<extractor>.pt)",
    )
    group.add_argument(
        "--precompute-features",
        action="store_const",
        const=True,
        help="hsfa/pca: compute the frozen features once per step (fast path, MlpPolicy)",
    )
    group.add_argument(
        "--trainable", action="store_const", const=True, help="hsfa: train the hSFA too"
    )
    group.add_argument(
        "--feature-scale",
        type=positive_float,
        default=None,
        help="hsfa/pca: multiply the fitted features by this before the policy's MLP "
        "(0.25: hSFA's clipped outputs into [-1, 1]; default 1)",
    )
    group.add_argument(
        "--refit-at",
        type=_step_list,
        default=None,
        help="hsfa-online: the steps after which the hSFA is fitted on the agent's frames "
        f"(default {','.join(map(str, DEFAULT_REFITS))})",
    )
    group.add_argument(
        "--window",
        type=positive_int,
        default=None,
        help=f"hsfa-online: the latest frames the fits use (default {DEFAULT_WINDOW:,})",
    )
    group.add_argument(
        "--no-align",
        dest="align",
        action="store_const",
        const=False,
        help="hsfa-online: do not rotate a refit's features onto the previous ones",
    )
    group.add_argument(
        "--slowness-coef",
        type=non_negative_float,
        default=None,
        help="naturecnn-slow: weight of the auxiliary slowness loss "
        f"(default {DEFAULT_SLOWNESS_COEF})",
    )
    group.add_argument(
        "--slowness-head",
        type=non_negative_int,
        default=None,
        help="naturecnn-slow: outputs of the linear head on NatureCNN's 512 features that the "
        f"loss is taken on; 0: on the features themselves (default {DEFAULT_SLOWNESS_HEAD})",
    )


def _step_list(text: str) -> tuple[int, ...]:
    """ "10000,20000,40000" -> (10000, 20000, 40000): ascending positive step counts."""
    try:
        steps = tuple(int(part.replace("_", "")) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated step counts such as 10000,20000,40000, got {text!r}"
        ) from None
    if steps[0] < 1 or any(b <= a for a, b in zip(steps, steps[1:], strict=False)):
        raise argparse.ArgumentTypeError(f"the steps must be positive and ascending, got {text}")
    return steps


def _rollout(args: argparse.Namespace) -> tuple[Rollout, str]:
    """The rollout and VecEnv kind from --paper-exact, --n-envs, --vec-env and --workers."""
    if args.paper_exact and args.n_envs not in (None, 1):
        raise ValueError(
            f"--paper-exact steps one environment, but --n-envs is {args.n_envs}: drop one "
            "of the two"
        )
    n_envs = 1 if args.paper_exact else (Rollout().n_envs if args.n_envs is None else args.n_envs)
    in_process = "--paper-exact" if args.paper_exact else "--n-envs 1" if n_envs == 1 else None
    if args.workers is not None and (in_process or args.vec_env != "workers"):
        raise ValueError(
            f"--workers is for --vec-env workers, not for "
            f"{in_process or f'--vec-env {args.vec_env}'}: drop --workers"
        )
    if n_envs == 1:  # one environment x 128 steps is the paper's own setting, in this process
        return Rollout.paper_exact(), "dummy"
    workers = Rollout().workers if args.workers is None else args.workers
    try:
        return Rollout(n_envs, workers if args.vec_env == "workers" else 0), args.vec_env
    except ValueError as err:
        raise ValueError(f"--n-envs: {err}") from None


def _kind_options(args: argparse.Namespace) -> dict[str, Any]:
    """The extractor's options from the flags given; ValueError naming a flag of another
    kind and the kinds it is for."""
    names = {name for kind in RECIPES.values() for name in _option_names(kind)}
    given = {name: getattr(args, name) for name in names if getattr(args, name, None) is not None}
    own = _option_names(recipe(args.extractor))
    foreign = [
        f"--{_flag(name)} is for --extractor "
        + " or ".join(r.name for r in RECIPES.values() if name in _option_names(r))
        for name in given
        if name not in own
    ]
    if foreign:
        raise ValueError("; ".join(foreign))
    return given


def _option_names(kind: Any) -> set[str]:
    return {f.name for f in dataclasses.fields(kind.options_class)}


def _flag(option: str) -> str:
    return {"align": "no-align"}.get(option, option.replace("_", "-"))


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The library's :class:`TrainConfig` from the command line; ValueError naming a flag."""
    if args.advantage_floor is not None and args.advantage_norm is not None:
        flag = "--advantage-norm" if args.advantage_norm else "--no-advantage-norm"
        raise ValueError(f"--advantage-floor is a normalisation of its own: drop it or {flag}")
    rollout, vec_env = _rollout(args)
    return TrainConfig(
        env=args.env,
        extractor=args.extractor,
        algo=args.algo,
        options=_kind_options(args),
        steps=args.steps,
        seed=args.seed,
        rollout=rollout,
        vec_env=vec_env,
        run_dir=args.run_dir,
        checkpoint_every=args.checkpoint_every,
        resume=args.resume,
        ent_coef=args.ent_coef,
        advantage_norm=args.advantage_norm,
        advantage_floor=args.advantage_floor,
        zero_value_head=args.zero_value_head,
        device=args.device,
        threads=args.threads,
        progress=not args.no_progress,
        verbose=args.verbose,
    )


def main(argv: Sequence[str] | None = None) -> RunFiles:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        config = config_from_args(args)
    except ValueError as err:
        parser.error(str(err))
    try:
        return train(config)
    except TrainingError as err:
        parser.error(str(err))
    except TrainingStopped as stop:
        rerun = ["python", "-m", "experiments.train", *argv]
        rerun += ["--resume"] * ("--resume" not in argv)
        parser.exit(stop.status, f"{stop}. Continue with:\n  {shlex.join(rerun)}\n")


if __name__ == "__main__":
    run_command(main, "python -m experiments.train")
