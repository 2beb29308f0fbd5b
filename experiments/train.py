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
    monitor/          per-episode lengths and rewards (SB3 Monitor csv)
    feature_model.pt  with --precompute-features: the fitted model the features come from,
                      its SHA-256 in run.json (resume, evaluate, analyze and diagnose refuse
                      another file); hsfa-online: the last online hSFA
    online.json, online_hsfa.pt, online_window.npz
                      hsfa-online: the online hSFA's state at the last checkpoint (the
                      window only while fits remain)

--extractor hsfa-online needs no data or model file: an hSFA is fitted on the agent's own
frames after the steps of --refit-at (agents.OnlineHSFAVecEnv); --extractor naturecnn-slow
trains NatureCNN with PPO plus --slowness-coef x a slowness loss (agents.SlownessPPO).

--resume continues a run from its checkpoint: the step count and the TensorBoard curves go on
where the checkpoint left them. Ctrl-C or SIGTERM stops a run after the environment step under
way and checkpoints it there (a second one stops at once); a stopped run, or one whose
environment worker died, says so, with the step of its checkpoint and the command that
continues it. A run stopped that way exits with status 75 (``os.EX_TEMPFAIL``: try again).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.logger import configure
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import VecEnv
from torch.utils.tensorboard import SummaryWriter

from agents import (
    ADAM_KWARGS,
    DEFAULT_REFITS,
    DEFAULT_SLOWNESS_COEF,
    DEFAULT_SLOWNESS_HEAD,
    DEFAULT_WINDOW,
    MULTI_ENV_PPO_KWARGS,
    PAPER_PPO_KWARGS,
    RECIPES,
    AtomicCheckpoint,
    GracefulStop,
    HParamsLogger,
    ProgressBar,
    Rollout,
    TrainingDiagnostics,
    WorkerDiedError,
    make_ppo,
    seed_envs,
    signals_held,
)
from experiments.interrupts import run_command
from experiments.options import (
    non_negative_float,
    non_negative_int,
    output_folder,
    positive_float,
    positive_int,
    random_seed,
    torch_device,
)
from experiments.registry import EXTRACTORS, TASKS, default_model_path, recipe
from experiments.runs import (
    ClaimedError,
    RunFiles,
    claim_run,
    default_run_dir,
    load_agent,
    read_scalars,
)
from experiments.vec_env import VEC_ENVS, make_env, task_ids
from torch_sfa.io import atomic_path, file_sha256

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
        "--steps",
        type=int,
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
    parser.add_argument("--checkpoint-every", type=int, default=50_000, help="steps")
    parser.add_argument("--resume", action="store_true", help="continue from the latest checkpoint")
    parser.add_argument(
        "--device", type=torch_device, default="auto", help="torch device (auto: CUDA if available)"
    )
    parser.add_argument(
        "--threads",
        type=int,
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
        type=int,
        default=default.workers,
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


#: the ``--flags`` that set an extractor kind's own options (agents.Options fields)
KIND_OPTIONS = (
    "model", "precompute_features", "trainable", "feature_scale", "refit_at", "window",
    "align", "slowness_coef", "slowness_head",
)  # fmt: skip


def _check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    ids = task_ids()
    if args.env not in ids:
        parser.error(f"unknown env {args.env!r}; choose one of: {', '.join(ids)}")
    for name in ("steps", "checkpoint_every", "threads", "workers"):
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1, got {value}")
    _check_rollout(parser, args)
    if args.advantage_floor is not None and args.advantage_norm is not None:
        flag = "--advantage-norm" if args.advantage_norm else "--no-advantage-norm"
        parser.error(f"--advantage-floor is a normalisation of its own: drop it or {flag}")
    args.recipe = recipe(args.extractor)
    args.model_given = args.model is not None
    if args.recipe.fitted:
        _check_model(parser, args)
    try:
        args.options = _kind_options(args)
        args.recipe.check_training(args.options, args.steps, args.rollout.n_envs)
    except ValueError as err:
        parser.error(str(err))
    if args.run_dir is None:
        args.run_dir = default_run_dir(args.env, args.extractor, args.seed)


def _check_rollout(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """args.rollout from --paper-exact, --n-envs, --vec-env and --workers."""
    if args.paper_exact:
        if args.n_envs not in (None, 1):
            parser.error(
                f"--paper-exact steps one environment, but --n-envs is {args.n_envs}: "
                "drop one of the two"
            )
        args.rollout = Rollout.paper_exact()
    else:
        n_envs = Rollout().n_envs if args.n_envs is None else args.n_envs
        try:
            args.rollout = Rollout(n_envs, args.workers if args.vec_env == "workers" else 0)
        except ValueError as err:
            parser.error(f"--n-envs: {err}")
    if args.rollout.n_envs == 1:  # one environment x 128 steps is the paper's own setting,
        args.rollout, args.vec_env = Rollout.paper_exact(), "dummy"  # with no worker process


def _check_model(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """--model of a fitted extractor: its default, and a file unless resuming."""
    if args.model is None:
        args.model = default_model_path(args.env, args.extractor)
    if args.model.is_dir():
        parser.error(
            f"--model {args.model} is a folder: name the .pt file fit_{args.extractor} wrote"
        )
    if not args.model.is_file() and not args.resume:
        parser.error(
            f"no fitted {args.extractor} model at {args.model}: fit one with "
            f"`python -m experiments.fit_{args.extractor} --data DATA.npz --out {args.model}` "
            f"(`make {args.model}` for StarMaze) or pass --model"
        )


def _kind_options(args: argparse.Namespace) -> Any:
    """The extractor's options from the flags given; ValueError naming a flag of another
    kind and the kinds it is for."""
    given = {name: getattr(args, name) for name in KIND_OPTIONS if getattr(args, name) is not None}
    if "model" in given:
        given["model"] = str(given["model"])
    own = _option_names(args.recipe)
    foreign = [
        f"--{_flag(name)} is for --extractor "
        + " or ".join(r.name for r in RECIPES.values() if name in _option_names(r))
        for name in given
        if name not in own
    ]
    if foreign:
        raise ValueError("; ".join(foreign))
    return args.recipe.options(**given)


def _option_names(kind: Any) -> set[str]:
    return {f.name for f in dataclasses.fields(kind.options_class)}


def _flag(option: str) -> str:
    return {"align": "no-align"}.get(option, option.replace("_", "-"))


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    rollout = args.rollout
    return {
        "env": args.env,
        "extractor": args.extractor,
        **args.options.record(),
        "seed": args.seed,
        "n_envs": rollout.n_envs,
        "paper_exact": rollout.is_paper_exact,
        "rollout": rollout.describe(),
        "ppo": _ppo_kwargs(args),
        "value_init": _value_init(args),
        "env_seeds": "SeedSequence",
        "optimizer": {"class": "Adam", **ADAM_KWARGS},
        "vec_env": args.vec_env,
        "workers": rollout.workers,
    }


def _ppo_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """PPO's settings for this run: the paper's, with the rollout and the flags that change them."""
    return {
        **PAPER_PPO_KWARGS,
        "n_steps": args.rollout.n_steps,
        "ent_coef": args.ent_coef,
        "normalize_advantage": bool(args.advantage_norm) and args.advantage_floor is None,
        "advantage_floor": args.advantage_floor,
    }


def _value_init(args: argparse.Namespace) -> str:
    return "zero" if args.zero_value_head else "orthogonal"


def _feature_wrap(args: argparse.Namespace, model: Path | None) -> Callable | None:
    """The wrapper that gives the policy its features from ``model`` in the environments
    (the fast path), or None.

    With worker processes on the CPU the features are computed in the workers, batched over
    each worker's environments; on CUDA in this process.
    """
    device = args.device
    if args.vec_env == "workers" and get_device(device).type == "cpu":
        device = "cpu"
    options = args.options
    if model is not None:
        options = dataclasses.replace(options, model=str(model))
    return args.recipe.feature_wrap(options, device)


def _resolve_rollout_defaults(args: argparse.Namespace, saved: dict[str, Any] | None) -> None:
    """Fill the PPO settings not given (None) from the rollout's defaults, or, resuming, from
    the run's own ``saved`` PPO settings: runs from before they were recorded had SB3's
    normalisation and the paper's entropy coefficient."""
    defaults = args.rollout.ppo_kwargs if saved is None else Rollout.paper_exact().ppo_kwargs
    defaults.update({k: saved[k] for k in defaults if saved and k in saved})
    if args.advantage_norm is None:
        args.advantage_norm = defaults["normalize_advantage"]
    if args.ent_coef is None:
        args.ent_coef = defaults["ent_coef"]


def _check_resumable(args: argparse.Namespace, run: RunFiles) -> None:
    """ValueError unless the run in ``run`` was trained with the settings asked for now."""
    saved = run.read_settings()
    now = _settings(args)
    # runs from before the setting was recorded had n_steps 128, so one env was paper-exact
    saved.setdefault("paper_exact", saved.get("n_envs") == 1)
    if args.model_given and saved.get("model") not in (None, str(args.model)):
        raise ValueError(
            f"{run.root} was trained on --model {saved['model']}, not {args.model}; a resumed "
            "run goes on with its own copy of its model: drop --model or choose another --run-dir"
        )
    # runs from before these settings were recorded had the defaults
    saved.setdefault("value_init", "orthogonal")
    saved_ppo = {**Rollout.paper_exact().ppo_kwargs, "advantage_floor": None}
    saved_ppo.update(saved.get("ppo", {}))
    tuned_ppo = ("ent_coef", "normalize_advantage", "advantage_floor")
    for key in tuned_ppo:
        saved[key], now[key] = saved_ppo[key], now["ppo"][key]
    keys = ("env", "extractor", "seed", "n_envs", "paper_exact", *tuned_ppo, "value_init")
    differences = [(key, saved.get(key), now.get(key)) for key in keys]
    own = args.recipe.options_class.from_record(saved)
    differences += [(key, old, new) for key, new, old in args.options.differences(own)]
    for key, old, new in differences:
        if old != new:
            flag = ""
            if key in ("n_envs", "paper_exact"):
                flag = "--paper-exact" if saved["paper_exact"] else f"--n-envs {saved['n_envs']}"
                flag = f" ({flag})"
            raise ValueError(
                f"{run.root} is a run with {key}={old!r}, not {new!r}; "
                f"resume it with its own settings{flag} or choose another --run-dir"
            )


def _resume(args: argparse.Namespace, run: RunFiles, env: VecEnv) -> PPO:
    model = load_agent(run.training_state(), env=env, device=args.device, cls=args.recipe.algorithm)
    args.recipe.restore(env, run.root, model.num_timesteps)
    return model


def _purge_logs_after(tb_dir: Path, step: int) -> None:
    """Make TensorBoard drop what an interrupted run logged after ``step`` (its checkpoint;
    -1: all of it)."""
    SummaryWriter(str(tb_dir), purge_step=step + 1).close()


def _save_agent(args: argparse.Namespace, run: RunFiles, model: PPO, env: VecEnv) -> None:
    """The training state to the checkpoint, the self-contained agent to model.zip; Ctrl-C
    and SIGTERM wait until all is written."""
    with signals_held():
        agent = args.recipe.pixel_agent(model, env, args.options, run.feature_model)
        with atomic_path(run.checkpoint) as tmp:
            model.save(tmp)
        with atomic_path(run.final) as tmp:
            agent.save(tmp)


def _diagnostics(args: argparse.Namespace, run: RunFiles, step: int) -> TrainingDiagnostics:
    """The per-update diagnostics, counting on from a resumed run's rewarded episodes; with
    the bound of the features the policy sees, where they are clipped."""
    bound = args.recipe.feature_bound(args.options, run.feature_model)
    rewarded = 0
    if step:
        steps, values = read_scalars(run.tensorboard, "diagnostics/rewarded_episodes")
        before = values[steps <= step]
        rewarded = int(before[-1]) if len(before) else 0
    return TrainingDiagnostics(bound, rewarded)


def _stop_message(what: str, run: RunFiles, argv: Sequence[str]) -> str:
    saved = run.training_state()
    step = PPO.load(saved, device="cpu").num_timesteps if saved is not None else 0
    rerun = " ".join(
        ["python -m experiments.train", *argv, *(["--resume"] * ("--resume" not in argv))]
    )
    where = f"its last checkpoint, {saved}, holds step {step:,}" if saved else "no checkpoint yet"
    return f"training stopped: {what}; {where}. Continue with:\n  {rerun}\n"


def main(argv: Sequence[str] | None = None) -> RunFiles:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    _check_args(parser, args)
    if args.threads is None:
        args.threads = args.rollout.training_threads(args.recipe.precomputed(args.options))
    if args.threads:
        torch.set_num_threads(args.threads)
    run = RunFiles(args.run_dir)
    claim = claim_run(run.root)  # a second training of this folder is refused at once
    try:
        claim.acquire()
    except ClaimedError as err:
        parser.error(str(err))
    except OSError as err:
        parser.error(f"cannot write the run folder {run.root}: {err.strerror or err}")
    try:
        return _train(parser, args, argv, run)
    finally:
        claim.release()


def _train(
    parser: argparse.ArgumentParser, args: argparse.Namespace, argv: list[str], run: RunFiles
) -> RunFiles:
    latest = run.training_state()
    resuming = args.resume and latest is not None
    if latest is not None and not args.resume:
        parser.error(f"{run.root} already holds a run: pass --resume to continue it, or --run-dir")
    if args.resume and latest is None and args.model is not None and not args.model.is_file():
        parser.error(f"nothing to resume in {run.root}, and no fitted model at {args.model}")
    try:
        _resolve_rollout_defaults(args, run.read_settings().get("ppo", {}) if resuming else None)
        if resuming:
            _check_resumable(args, run)
        env = _open_env(args, run, resuming)
    except (ValueError, FileNotFoundError, TypeError, WorkerDiedError) as err:
        parser.error(str(err))
    try:
        model = _resume(args, run, env) if resuming else _new_agent(args, run, env)
    except (ValueError, FileNotFoundError, TypeError) as err:
        env.close()
        parser.error(str(err))
    if model.num_timesteps >= args.steps:
        print(f"{run.root} has {model.num_timesteps} >= {args.steps} steps already")
        if not run.curve.is_file():
            run.write_curve(model.num_timesteps)
        env.close()
        return run
    if resuming:
        print(f"resuming {run.root} at step {model.num_timesteps}")
        _purge_logs_after(run.tensorboard, model.num_timesteps)
    start_steps, start = model.num_timesteps, time.perf_counter()
    stopped = _learn(args, run, model, env, resuming)
    if stopped is not None:
        env.close()
        model.logger.close()
        status, what = stopped
        parser.exit(status, _stop_message(what, run, argv))
    seconds = time.perf_counter() - start
    _save_agent(args, run, model, env)
    model.logger.close()
    env.close()
    run.write_curve(model.num_timesteps)
    _print_summary(run, model, model.num_timesteps - start_steps, seconds)
    return run


def _open_env(args: argparse.Namespace, run: RunFiles, resuming: bool) -> VecEnv:
    """The training environments, wrapped as the extractor needs; resuming a run on the fast
    path, its features come from the run's checked copy of its model."""
    checked = resuming and args.recipe.fitted and args.recipe.precomputed(args.options)
    feature_model = run.checked_feature_model() if checked else None
    env = make_env(
        args.env,
        args.rollout.n_envs,
        args.seed,
        run.monitor,
        append_monitor=resuming,
        vec_env=args.vec_env,
        workers=args.rollout.workers,
        wrap=_feature_wrap(args, feature_model),
    )
    # an online hSFA's fits may use the cores of the worker processes, which wait meanwhile
    fit_threads = max(args.threads or 1, args.rollout.workers)
    return args.recipe.wrap_env(env, args.options, device=args.device, fit_threads=fit_threads)


def _new_agent(args: argparse.Namespace, run: RunFiles, env: VecEnv) -> PPO:
    """A new agent, with run.json (and on the fast path a copy of the fitted model) written."""
    model = make_ppo(
        env,
        args.recipe,
        device=args.device,
        seed=args.seed,
        ent_coef=args.ent_coef,
        advantage_floor=args.advantage_floor,
        zero_value_head=args.zero_value_head,
        **({} if args.advantage_floor else {"normalize_advantage": args.advantage_norm}),
        **args.options.as_kwargs(),
    )
    run.root.mkdir(parents=True, exist_ok=True)
    settings = _settings(args)
    if args.recipe.fitted and args.recipe.precomputed(args.options):
        with atomic_path(run.feature_model) as tmp:
            shutil.copyfile(args.model, tmp)
        settings["feature_model_sha256"] = file_sha256(run.feature_model)
    run.write_settings(settings)
    if run.tensorboard.is_dir():  # a run stopped before its first checkpoint
        _purge_logs_after(run.tensorboard, -1)
    return model


def _learn(
    args: argparse.Namespace, run: RunFiles, model: PPO, env: VecEnv, resuming: bool
) -> tuple[int, str] | None:
    """Train to --steps with checkpoints, diagnostics and the kind's callbacks; (exit status,
    what stopped it) if a signal, Ctrl-C or a dead worker stopped it first."""
    seed_envs(env, args.seed, model.num_timesteps if resuming else 0)
    model.set_logger(
        configure(str(run.tensorboard), ["tensorboard"] + (["stdout"] if args.verbose else []))
    )
    save_state = args.recipe.checkpoint_state(env, run.root)
    stop = GracefulStop()
    callbacks = [
        AtomicCheckpoint(run.checkpoint, args.checkpoint_every, save_state, stop),
        _diagnostics(args, run, model.num_timesteps if resuming else 0),
        HParamsLogger({**run.read_settings(), "steps": args.steps}),
        *args.recipe.callbacks(env),
        *([] if args.no_progress else [ProgressBar()]),
    ]
    print(f"training {run.root}: {args.rollout.describe()}")
    try:
        with stop:
            model.learn(
                total_timesteps=args.steps - model.num_timesteps,
                callback=callbacks,
                reset_num_timesteps=not resuming,
            )
    except (WorkerDiedError, KeyboardInterrupt) as err:
        return 1, str(err) or "interrupted (Ctrl-C)"
    if stop.requested is not None and model.num_timesteps < args.steps:
        # EX_TEMPFAIL: stopped on request with nothing lost, as a study's executor understands
        return os.EX_TEMPFAIL, f"the process got {stop.requested}"
    return None


def _print_summary(run: RunFiles, model: PPO, steps: int, seconds: float) -> None:
    lengths = [info["l"] for info in model.ep_info_buffer]
    print(
        f"trained {run.root} to {model.num_timesteps} steps in {seconds / 60:.1f} min "
        f"({steps / seconds:.0f} steps/s on {model.device})"
    )
    if lengths:
        print(f"mean episode length over the last {len(lengths)} episodes: {np.mean(lengths):.1f}")
    print(f"final agent: {run.final}  (PPO.load it; it acts on raw observations)")
    print(f"TensorBoard logs: {run.tensorboard}  (view: tensorboard --logdir {run.tensorboard})")


if __name__ == "__main__":
    run_command(main, "python -m experiments.train")
