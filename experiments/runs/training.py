"""Training PPO with a features extractor into a run folder, as a library function.

    from experiments.runs.training import TrainConfig, train

    run = train(TrainConfig(extractor="hsfa", steps=300_000, seed=10,
                            options={"precompute_features": True}))
    run.final      # runs/StarMazeArm_hsfa_s10/model.zip: PPO.load it, it acts on pixels

``TrainConfig(algo="recurrent-ppo")`` trains sb3-contrib's RecurrentPPO instead (an LSTM
policy, :mod:`agents.algorithms`), with the same settings; run.json records the algorithm.

:func:`train` claims the run folder, builds or resumes the agent through its extractor's
recipe (:mod:`agents.recipes`), trains with atomic checkpoints, per-update diagnostics and
TensorBoard logs, and writes the final agent and curve.json (the files: :class:`RunFiles`).
What stops it before it starts raises :class:`TrainingError`, its message naming the fix; a
signal, Ctrl-C or a dead environment worker during training raises :class:`TrainingStopped`
once the checkpoint is written. ``python -m experiments.train`` is its command line.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import shutil
import time
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.logger import Logger, TensorBoardOutputFormat, configure
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import VecEnv
from torch.utils.tensorboard import SummaryWriter

from agents import (
    ADAM_KWARGS,
    DEFAULT_ALGORITHM,
    PAPER_PPO_KWARGS,
    Algorithm,
    AtomicCheckpoint,
    GracefulStop,
    HParamsLogger,
    Options,
    ProgressBar,
    Recipe,
    Rollout,
    TrainingDiagnostics,
    WorkerDiedError,
    algorithm_named,
    make_ppo,
    seed_envs,
    signals_held,
)
from experiments.cli.machine import cpu_model
from experiments.cli.options import torch_device
from experiments.registry import LAYOUTS, TASKS, default_model_path, recipe
from experiments.runs.files import (
    ClaimedError,
    NotAnAgentError,
    RunFiles,
    check_writable,
    claim_run,
    default_run_dir,
    load_agent,
    read_scalars,
    recorded_machines,
)
from experiments.runs.vec_env import make_env, task_ids
from torch_sfa.io import atomic_path, file_sha256

__all__ = ["TrainConfig", "TrainingError", "TrainingStopped", "train"]


class TrainingError(ValueError):
    """A setting, file or run folder that stops a training before it starts; the message
    names the problem and the fix."""


class TrainingStopped(RuntimeError):
    """A training stopped by a signal, Ctrl-C or a dead environment worker, its checkpoint
    written.

    Attributes:
        status: the exit status that says so (``os.EX_TEMPFAIL`` for a requested stop: try
            again; 1 otherwise).
        checkpoint: the checkpoint it continues from (None if none was written yet).
        step: the checkpoint's step count.
    """

    def __init__(self, what: str, status: int, checkpoint: Path | None, step: int) -> None:
        where = (
            f"its last checkpoint, {checkpoint}, holds step {step:,}"
            if checkpoint
            else "no checkpoint yet"
        )
        super().__init__(f"training stopped: {what}; {where}")
        self.status, self.checkpoint, self.step = status, checkpoint, step


@dataclasses.dataclass
class TrainConfig:
    """What :func:`train` trains: the task, the extractor and its options, the rollout and
    PPO's settings, and where the run goes.

    Attributes:
        env: gymnasium id of the task.
        extractor: a kind of :data:`agents.RECIPES`.
        algo: the algorithm that trains it, one of :data:`agents.ALGORITHMS`: "ppo" (the
            kind's own PPO) or "recurrent-ppo" (sb3-contrib's RecurrentPPO, an LSTM policy).
        options: the kind's options (an :class:`agents.Options` or a mapping of its fields);
            a fitted kind without ``model`` takes models/<layout>_<extractor>.pt.
        steps: total environment steps.
        seed: the run's seed (its environments' seeds are spawned from it).
        rollout: how each update's 128 steps are collected.
        vec_env: "workers", "subproc" or "dummy" (:mod:`experiments.runs.vec_env`).
        run_dir: the run folder (default runs/<task>_<extractor>_s<seed>).
        checkpoint_every: steps between atomic checkpoints.
        resume: continue the run in ``run_dir`` from its checkpoint.
        ent_coef, advantage_norm: PPO's entropy coefficient and per-minibatch advantage
            normalisation (None: the rollout's default, or a resumed run's own).
        advantage_floor: normalise by max(std, floor) per rollout instead (None: no).
        zero_value_head: start the value head at zero.
        device: torch device; threads: torch CPU threads (None: the rollout's choice).
        progress: show a progress bar; verbose: print SB3's tables.
    """

    env: str = TASKS["StarMazeArm"].env_id
    extractor: str = "hsfa"
    algo: str = DEFAULT_ALGORITHM
    options: Options | Mapping[str, Any] = dataclasses.field(default_factory=dict)
    steps: int = TASKS["StarMazeArm"].paper_steps
    seed: int = 0
    rollout: Rollout = dataclasses.field(default_factory=Rollout)
    vec_env: str = "workers"
    run_dir: Path | None = None
    checkpoint_every: int = 50_000
    resume: bool = False
    ent_coef: float | None = None
    advantage_norm: bool | None = None
    advantage_floor: float | None = None
    zero_value_head: bool = False
    device: torch.device | str = "auto"
    threads: int | None = None
    progress: bool = True
    verbose: bool = False
    #: whether ``options`` named the model (a resumed run keeps its own copy of its model)
    _model_given: bool = dataclasses.field(default=False, init=False, repr=False)

    @property
    def recipe(self) -> Recipe:
        return recipe(self.extractor)

    @property
    def algorithm(self) -> Algorithm:
        return algorithm_named(self.algo)

    @property
    def agent_class(self) -> type:
        """The class that trains the run: the algorithm's, or the kind's own PPO subclass."""
        return self.recipe.algorithm_class(self.algorithm)

    @property
    def model(self) -> Path | None:
        """The fitted model's file (None for a kind that has none)."""
        model = getattr(self.options, "model", None)
        return None if model is None else Path(model)


def train(config: TrainConfig) -> RunFiles:
    """Train (or resume) the run that ``config`` describes; returns its files.

    Raises:
        TrainingError: a bad setting, a missing or wrong model file, a run folder that holds
            another run or is claimed by another training.
        TrainingStopped: stopped during training, with its checkpoint written.
    """
    config = _checked(config)
    if config.threads:
        torch.set_num_threads(config.threads)
    run = RunFiles(config.run_dir)
    claim = claim_run(run.root)  # a second training of this folder is refused at once
    try:
        claim.acquire()
    except ClaimedError as err:
        raise TrainingError(str(err)) from None
    except OSError as err:
        raise TrainingError(
            f"cannot write the run folder {run.root}: {err.strerror or err}"
        ) from None
    try:
        return _train(config, run)
    finally:
        claim.release()


def _checked(config: TrainConfig) -> TrainConfig:
    """A copy of ``config`` with its defaults filled in; TrainingError for a bad setting."""
    ids = task_ids()
    if config.env not in ids:
        raise TrainingError(f"unknown env {config.env!r}; choose one of: {', '.join(ids)}")
    collecting = {layout.env_id: layout for layout in LAYOUTS.values()}
    if config.env in collecting:
        tasks = [t.env_id for t in TASKS.values() if t.layout == collecting[config.env]]
        warnings.warn(
            f"{config.env} has no target, so no reward: it is for collecting random-walk "
            f"data; to learn the task, train on {' or '.join(tasks)}",
            stacklevel=2,
        )
    _check_numbers(config)
    for name in ("resume", "progress"):
        if not isinstance(getattr(config, name), bool):
            raise TrainingError(f"{name} must be True or False, got {getattr(config, name)!r}")
    if not isinstance(config.rollout, Rollout):
        raise TrainingError(
            "rollout must be an agents.Rollout, e.g. Rollout(16, 2) or Rollout.paper_exact(); "
            f"got {config.rollout!r}"
        )
    if not isinstance(config.options, (Options, Mapping)):
        raise TrainingError(
            f"options must be the kind's Options or a mapping of its fields, e.g. "
            f'{{"precompute_features": True}}; got {type(config.options).__name__}'
        )
    try:
        torch.device("cpu" if config.device == "auto" else config.device)  # auto: SB3's choice
        torch_device(str(config.device))  # one this machine has: no silent CPU fallback
    except (RuntimeError, TypeError):
        raise TrainingError(f"device {config.device!r} is not a torch device, e.g. cpu") from None
    except argparse.ArgumentTypeError as err:
        raise TrainingError(f"device: {err}".replace("--device ", "device=")) from None
    try:
        kind = config.recipe
        options = config.options
        if not isinstance(options, Options):
            plain = {k: v.item() if isinstance(v, np.generic) else v for k, v in options.items()}
            options = kind.options(**_with_default_model(config, plain))
        kind.check_training(options, config.steps, config.rollout.n_envs)
        kind.algorithm_class(config.algorithm)  # a kind and algorithm that do not combine
        config.algorithm.check(advantage_floor=config.advantage_floor)
    except ValueError as err:
        raise TrainingError(str(err)) from None
    given = dict(config.options) if not isinstance(config.options, Options) else {}
    config = dataclasses.replace(config, options=options)
    config._model_given = "model" in given or isinstance(config.options, Options)
    if kind.fitted:
        _check_model(config)
    if config.run_dir is None:
        config.run_dir = default_run_dir(config.env, config.extractor, config.seed)
    config.run_dir = Path(config.run_dir)
    if config.threads is None:
        config.threads = config.rollout.training_threads(kind.precomputed(options))
    return config


def _check_numbers(config: TrainConfig) -> None:
    """TrainingError naming a count, seed or PPO setting out of its range."""
    for name in ("steps", "checkpoint_every", "threads", "seed"):  # numpy counts are counts
        if isinstance(getattr(config, name), np.integer):
            setattr(config, name, int(getattr(config, name)))
    for name in ("steps", "checkpoint_every", "threads"):
        value = getattr(config, name)
        if value is None and name != "threads":  # threads None: the rollout's choice
            raise TrainingError(f"{name} must be a whole number, got None")
        if value is not None and (isinstance(value, bool) or not isinstance(value, int)):
            raise TrainingError(f"{name} must be a whole number, got {value!r}")
        if value is not None and value < 1:
            raise TrainingError(f"{name} must be at least 1, got {value}")
    if isinstance(config.seed, bool) or not isinstance(config.seed, int):
        raise TrainingError(f"seed must be a whole number, got {config.seed!r}")
    if not 0 <= config.seed < 2**32:
        raise TrainingError(f"seed must be in 0 .. 2**32 - 1, got {config.seed}")
    for name in ("ent_coef", "advantage_floor"):
        value = getattr(config, name)
        if value is not None and not (np.isfinite(value) and value >= 0):
            raise TrainingError(f"{name} must be a finite number >= 0, got {value}")
    if config.advantage_floor is not None and config.advantage_floor <= 0:
        raise TrainingError(f"advantage_floor must be positive, got {config.advantage_floor}")
    if config.advantage_floor is not None and config.advantage_norm is not None:
        raise TrainingError(
            "advantage_floor is a normalisation of its own: not with advantage_norm"
        )


def _with_default_model(config: TrainConfig, values: dict[str, Any]) -> dict[str, Any]:
    if config.recipe.fitted and values.get("model") is None:
        values["model"] = str(default_model_path(config.env, config.extractor))
    elif values.get("model") is not None:
        values["model"] = str(values["model"])
    return values


def _check_model(config: TrainConfig) -> None:
    """The fitted model: a file, unless a run is resumed (it has its own copy)."""
    model = config.model
    if model.is_dir():
        raise TrainingError(
            f"model {model} is a folder: name the .pt file fit_{config.extractor} wrote"
        )
    if not model.is_file() and not config.resume:
        fit = f"`python -m experiments.fit_{config.extractor} --data DATA.npz --out {model}`"
        if config._model_given:
            raise TrainingError(f"the model file {model} does not exist: fit it with {fit}")
        make = f" (or `make {model}`)" if model.name.startswith("starmaze_") else ""
        raise TrainingError(
            f"no fitted {config.extractor} model at {model}, the default for {config.env}: "
            f"fit it with {fit}{make}, or name another model file (options['model'], --model)"
        )


def _train(config: TrainConfig, run: RunFiles) -> RunFiles:
    latest = run.training_state()
    resuming = config.resume and latest is not None
    if latest is not None and not config.resume:
        raise TrainingError(
            f"{run.root} already holds a run: pass --resume to continue it, or --run-dir"
        )
    model_file = config.model
    if config.resume and latest is None and model_file is not None and not model_file.is_file():
        raise TrainingError(f"nothing to resume in {run.root}, and no fitted model at {model_file}")
    if config.resume and latest is None:
        print(f"nothing to resume in {run.root} (no checkpoint): starting a new run", flush=True)
    try:
        if run.root.is_dir():  # an immutable folder or checkpoint would lose the steps trained
            fix = "make the run folder writable, or train into another --run-dir"
            check_writable(run.root, run.checkpoint, fix=fix)
        _resolve_rollout_defaults(config, run.read_settings().get("ppo", {}) if resuming else None)
        if resuming:
            _check_resumable(config, run)
        new_monitor = not run.monitor.exists()
        env = _open_env(config, run, resuming, new_monitor)
    except (ValueError, FileNotFoundError, TypeError, WorkerDiedError) as err:
        raise TrainingError(str(err)) from None
    try:
        model = _resume(config, run, env) if resuming else _new_agent(config, run, env)
    except (ValueError, FileNotFoundError, TypeError) as err:
        _close_refused(env, run, new_monitor)
        raise TrainingError(str(err)) from None
    if model.num_timesteps >= config.steps:
        print(f"{run.root} has {model.num_timesteps} >= {config.steps} steps already")
        if not run.curve.is_file():
            run.write_curve(model.num_timesteps)
        env.close()
        return run
    # what an interrupted run logged after its checkpoint (all of it before the first) goes
    purge_after = model.num_timesteps if resuming else -1
    if resuming:
        print(f"resuming {run.root} at step {model.num_timesteps}")
        _record_machine(run)  # where it trains on from here
    start_steps, start = model.num_timesteps, time.perf_counter()
    stopped = _learn(config, run, model, env, resuming, purge_after)
    if stopped is not None:
        env.close()
        model.logger.close()
        status, what = stopped
        checkpoint = run.training_state()
        step = load_agent(checkpoint, device="cpu").num_timesteps if checkpoint else 0
        raise TrainingStopped(what, status, checkpoint, step)
    seconds = time.perf_counter() - start
    _save_agent(config, run, model, env)
    model.logger.close()
    env.close()
    run.write_curve(model.num_timesteps)
    _print_summary(run, model, model.num_timesteps - start_steps, seconds)
    return run


def _settings(config: TrainConfig) -> dict[str, Any]:
    rollout = config.rollout
    return {
        "env": config.env,
        "extractor": config.extractor,
        "algorithm": config.algo,
        **config.options.record(),
        "seed": config.seed,
        "n_envs": rollout.n_envs,
        "paper_exact": rollout.is_paper_exact,
        "rollout": rollout.describe(),
        "ppo": _ppo_kwargs(config),
        "value_init": _value_init(config),
        "env_seeds": "SeedSequence",
        "optimizer": {"class": "Adam", **ADAM_KWARGS},
        "vec_env": config.vec_env,
        "workers": rollout.workers,
        "machines": [cpu_model()],
    }


def _ppo_kwargs(config: TrainConfig) -> dict[str, Any]:
    """PPO's settings for this run: the paper's, with the rollout and the flags that change them."""
    return {
        **PAPER_PPO_KWARGS,
        "n_steps": config.rollout.n_steps,
        "ent_coef": config.ent_coef,
        "normalize_advantage": bool(config.advantage_norm) and config.advantage_floor is None,
        "advantage_floor": config.advantage_floor,
    }


def _value_init(config: TrainConfig) -> str:
    return "zero" if config.zero_value_head else "orthogonal"


def _feature_wrap(config: TrainConfig, model: Path | None) -> Callable | None:
    """The wrapper that gives the policy its features from ``model`` in the environments
    (the fast path), or None.

    With worker processes on the CPU the features are computed in the workers, batched over
    each worker's environments; on CUDA in this process.
    """
    device = config.device
    if config.vec_env == "workers" and get_device(device).type == "cpu":
        device = "cpu"
    options = config.options
    if model is not None:
        options = dataclasses.replace(options, model=str(model))
    return config.recipe.feature_wrap(options, device)


def _resolve_rollout_defaults(config: TrainConfig, saved: dict[str, Any] | None) -> None:
    """Fill the PPO settings not given (None) from the rollout's defaults, or, resuming, from
    the run's own ``saved`` PPO settings: runs from before they were recorded had SB3's
    normalisation and the paper's entropy coefficient."""
    defaults = config.rollout.ppo_kwargs if saved is None else Rollout.paper_exact().ppo_kwargs
    defaults.update({k: saved[k] for k in defaults if saved and k in saved})
    if config.advantage_norm is None:
        config.advantage_norm = defaults["normalize_advantage"]
    if config.ent_coef is None:
        config.ent_coef = defaults["ent_coef"]


def _check_resumable(config: TrainConfig, run: RunFiles) -> None:
    """ValueError unless the run in ``run`` was trained with the settings asked for now."""
    saved = run.read_settings()
    now = _settings(config)
    # runs from before the setting was recorded had n_steps 128, so one env was paper-exact
    saved.setdefault("paper_exact", saved.get("n_envs") == 1)
    if saved.get("extractor") != config.extractor:
        raise ValueError(
            f"{run.root} is a run of the {saved.get('extractor')} extractor, not "
            f"{config.extractor}; resume it with --extractor {saved.get('extractor')} or choose "
            "another --run-dir"
        )
    trained_with = saved.get("algorithm") or DEFAULT_ALGORITHM  # runs from before: PPO
    if trained_with != config.algo:
        raise ValueError(
            f"{run.root} is a run of --algo {trained_with}, not {config.algo}; resume it with "
            f"--algo {trained_with} or choose another --run-dir"
        )
    if config._model_given and saved.get("model") not in (None, str(config.model)):
        raise ValueError(
            f"{run.root} was trained on --model {saved['model']}, not {config.model}; a resumed "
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
    own = config.recipe.options_class.from_record(saved)
    differences += [(key, old, new) for key, new, old in config.options.differences(own)]
    for key, old, new in differences:
        if old is None and key in ("env", "seed", "n_envs"):  # every run records these
            raise ValueError(
                f"{run.settings} does not record {key} (damaged or edited): restore it, or "
                "choose another --run-dir"
            )
        if old != new:
            flag = ""
            if key in ("n_envs", "paper_exact"):
                flag = "--paper-exact" if saved["paper_exact"] else f"--n-envs {saved['n_envs']}"
                flag = f" ({flag})"
            raise ValueError(
                f"{run.root} is a run with {key}={old!r}, not {new!r}; "
                f"resume it with its own settings{flag} or choose another --run-dir"
            )


def _resume(config: TrainConfig, run: RunFiles, env: VecEnv) -> PPO:
    state = run.training_state()
    try:
        model = load_agent(
            state, cls=config.agent_class, algorithm=config.algo, env=env, device=config.device
        )
    except NotAnAgentError as err:  # another algorithm's agent has a message of its own
        raise ValueError(
            f"{state} cannot be resumed: SB3 cannot load it ({err.reason}; "
            f"{state.stat().st_size} bytes). Restore it from a copy, or train afresh into "
            "another --run-dir"
        ) from None
    config.recipe.restore(env, run.root, model.num_timesteps)
    return model


def _record_machine(run: RunFiles) -> None:
    """Add this CPU to run.json's ``machines`` if the run has not trained on it before."""
    settings = run.read_settings()
    machines = recorded_machines(settings)
    if cpu_model() not in machines:
        run.write_settings({**settings, "machines": [*machines, cpu_model()]})


def _logger(run: RunFiles, verbose: bool, purge_after: int) -> Logger:
    """SB3's logger into the run's TensorBoard folder, its writer dropping what an earlier
    process logged after step ``purge_after``.

    The purge is the writer's own (``purge_step``): a separate purging writer can sort after
    the logger's file (TensorBoard orders event files by name, whose counter is not padded)
    and then drop the new curves instead.
    """
    logger = configure(str(run.tensorboard), ["tensorboard"] + (["stdout"] if verbose else []))
    for output in logger.output_formats:
        if isinstance(output, TensorBoardOutputFormat):
            output.writer.close()
            output.writer = SummaryWriter(str(run.tensorboard), purge_step=purge_after + 1)
    return logger


def _save_agent(config: TrainConfig, run: RunFiles, model: PPO, env: VecEnv) -> None:
    """The training state to the checkpoint, the self-contained agent to model.zip; Ctrl-C
    and SIGTERM wait until all is written."""
    with signals_held():
        agent = config.recipe.pixel_agent(model, env, config.options, run.feature_model)
        with atomic_path(run.checkpoint) as tmp:
            model.save(tmp)
        with atomic_path(run.final) as tmp:
            agent.save(tmp)


def _diagnostics(config: TrainConfig, run: RunFiles, step: int) -> TrainingDiagnostics:
    """The per-update diagnostics, counting on from a resumed run's rewarded episodes; with
    the bound of the features the policy sees, where they are clipped."""
    bound = config.recipe.feature_bound(config.options, run.feature_model)
    rewarded = 0
    if step:
        steps, values = read_scalars(run.tensorboard, "diagnostics/rewarded_episodes")
        before = values[steps <= step]
        rewarded = int(before[-1]) if len(before) else 0
    return TrainingDiagnostics(bound, rewarded)


def _open_env(config: TrainConfig, run: RunFiles, resuming: bool, new_monitor: bool) -> VecEnv:
    """The training environments, wrapped as the extractor needs; resuming a run on the fast
    path, its features come from the run's checked copy of its model. ``new_monitor``: the
    run has no monitor files yet (a refusal removes those the environments began)."""
    checked = resuming and config.recipe.fitted and config.recipe.precomputed(config.options)
    feature_model = run.checked_feature_model() if checked else None
    env = make_env(
        config.env,
        config.rollout.n_envs,
        config.seed,
        run.monitor,
        append_monitor=resuming,
        vec_env=config.vec_env,
        workers=config.rollout.workers,
        wrap=_feature_wrap(config, feature_model),
    )
    # an online hSFA's fits may use the cores of the worker processes, which wait meanwhile
    fit_threads = max(config.threads or 1, config.rollout.workers)
    try:
        return config.recipe.wrap_env(
            env, config.options, device=config.device, fit_threads=fit_threads
        )
    except BaseException:  # refused (e.g. a first refit too early)
        _close_refused(env, run, new_monitor)
        raise


def _close_refused(env: VecEnv, run: RunFiles, new_monitor: bool) -> None:
    """Close the environments of a training refused once they were open, and remove the
    monitor files they began where the run had none (a resumed run's are kept)."""
    env.close()
    if new_monitor:
        shutil.rmtree(run.monitor, ignore_errors=True)


def _new_agent(config: TrainConfig, run: RunFiles, env: VecEnv) -> PPO:
    """A new agent, with run.json (and on the fast path a copy of the fitted model) written."""
    model = make_ppo(
        env,
        config.recipe,
        algorithm=config.algorithm,
        device=config.device,
        seed=config.seed,
        ent_coef=config.ent_coef,
        advantage_floor=config.advantage_floor,
        zero_value_head=config.zero_value_head,
        **(
            {"normalize_advantage": config.advantage_norm} if config.advantage_floor is None else {}
        ),
        **config.options.as_kwargs(),
    )
    run.root.mkdir(parents=True, exist_ok=True)
    settings = _settings(config)
    if config.recipe.fitted and config.recipe.precomputed(config.options):
        with atomic_path(run.feature_model) as tmp:
            shutil.copyfile(config.model, tmp)
        settings["feature_model_sha256"] = file_sha256(run.feature_model)
    run.write_settings(settings)
    return model


def _learn(
    config: TrainConfig, run: RunFiles, model: PPO, env: VecEnv, resuming: bool, purge_after: int
) -> tuple[int, str] | None:
    """Train to --steps with checkpoints, diagnostics and the kind's callbacks; (exit status,
    what stopped it) if a signal, Ctrl-C or a dead worker stopped it first."""
    seed_envs(env, config.seed, model.num_timesteps if resuming else 0)
    model.set_logger(_logger(run, config.verbose, purge_after))
    save_state = config.recipe.checkpoint_state(env, run.root)
    stop = GracefulStop()
    callbacks = [
        AtomicCheckpoint(run.checkpoint, config.checkpoint_every, save_state, stop),
        _diagnostics(config, run, model.num_timesteps if resuming else 0),
        HParamsLogger({**run.read_settings(), "steps": config.steps}),
        *config.recipe.callbacks(env),
        *([] if not config.progress else [ProgressBar()]),
    ]
    print(f"training {run.root}: {config.rollout.describe()}")
    try:
        with stop:
            model.learn(
                total_timesteps=config.steps - model.num_timesteps,
                callback=callbacks,
                reset_num_timesteps=not resuming,
            )
    except (WorkerDiedError, KeyboardInterrupt) as err:
        return 1, str(err) or "interrupted (Ctrl-C)"
    if stop.requested is not None and model.num_timesteps < config.steps:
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
    loads = f"{type(model).__name__}.load it"
    print(f"final agent: {run.final}  ({loads}; it acts on raw observations)")
    logs = shlex.quote(str(run.tensorboard))
    print(f"TensorBoard logs: {run.tensorboard}  (view: tensorboard --logdir {logs})")
