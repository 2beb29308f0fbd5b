"""Run directories: where a training run keeps its files, and reading what runs logged.

    run = RunFiles(Path("runs/StarMazeArm_hsfa_s0"))
    run.settings, run.checkpoint, run.final, run.tensorboard   # run.json, checkpoint.zip, ...
    runs, skipped = find_runs(Path("runs"))                      # every run under a folder

``experiments.train`` writes a run directory, ``experiments.evaluate``, ``experiments.analyze``,
``experiments.report`` and ``experiments.reproduce`` read them through this module.
"""

from __future__ import annotations

import argparse
import errno
import fcntl
import json
import logging
import math
import os
import shlex
import shutil
import socket
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.registry import parse_run_name, run_name, short_name
from torch_sfa.io import atomic_path, file_sha256

__all__ = [
    "Claim",
    "ClaimedError",
    "claim_file",
    "claim_run",
    "atomic_folder",
    "DEFAULT_ROLLOUT",
    "EPISODE_SCHEME",
    "SEQUENTIAL_SCHEME",
    "TAG",
    "analysis_summary",
    "check_writable",
    "Run",
    "RunFiles",
    "default_run_dir",
    "find_runs",
    "load_agent",
    "load_run_agent",
    "NotAnAgentError",
    "read_scalars",
    "resolve_agent",
    "saved_steps",
    "training_seconds",
    "writing",
    "rollout_label",
]

#: the curve the paper's table reads: SB3's mean length of the last 100 episodes
TAG = "rollout/ep_len_mean"
#: points kept of each diagnostic curve in curve.json (every k-th update)
DIAGNOSTIC_POINTS = 500
#: the rollout of experiments.train's default, 16 environments x 8 steps (agents.Rollout)
DEFAULT_ROLLOUT = "16x8"
#: evaluation.json's "scheme": episode i seeded by its index (experiments.runs.episodes); a record
#: without one was played by SB3's evaluate_policy in one environment, as one seeded stream
EPISODE_SCHEME = "seeded-episodes"
SEQUENTIAL_SCHEME = "one environment"


def analysis_summary(folder: Path) -> Path:
    """The ``summary.json`` that experiments.analyze writes into its output ``folder``."""
    return Path(folder) / "summary.json"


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

    def checked_feature_model(self) -> Path:
        """:attr:`feature_model`, checked against the SHA-256 that run.json recorded when the
        run began (runs from before it was recorded are not checked). FileNotFoundError if it
        is missing; ValueError, naming both digests, if it is another file."""
        if not self.feature_model.is_file():
            raise FileNotFoundError(f"{self.feature_model} is missing: the run's features need it")
        recorded = self.read_settings().get("feature_model_sha256")
        if recorded is None:
            return self.feature_model
        found = file_sha256(self.feature_model)
        if found != recorded:
            raise ValueError(
                f"{self.feature_model} is not the model this run was trained on (sha256 "
                f"{found[:12]}..., run.json records {recorded[:12]}...): put the run's own model "
                "back, or train a new run on this one"
            )
        return self.feature_model

    @property
    def online(self) -> Any:
        """The online hSFA's state files (:class:`agents.online.OnlineStateFiles`)."""
        from agents.online import OnlineStateFiles

        return OnlineStateFiles(self.root)

    @property
    def evaluation(self) -> Path:
        """evaluation.json: experiments.evaluate's episode lengths of the final agent."""
        return self.root / "evaluation.json"

    @property
    def curve(self) -> Path:
        """curve.json: the run's :data:`TAG` curve and step count, written at the end of
        training; a few tens of KB, so it can be kept (committed, copied back from a cluster)
        when the agents and TensorBoard files are not."""
        return self.root / "curve.json"

    def training_state(self) -> Path | None:
        """The file a resumed run continues from: the checkpoint (written at the end too).

        Runs from before checkpoints were written at the end fall back to the latest model.
        """
        return self.checkpoint if self.checkpoint.is_file() else self.latest_model()

    def latest_model(self) -> Path | None:
        """Of the final model and the checkpoint, the agent trained further (the steps that
        each file records; the final model on a tie), or None. Where a file's steps cannot be
        read, the more recently written one (loading it then says what is wrong).

        (After a run is extended with a larger --steps, its checkpoints are further on than
        the previous final model; copying a run without its files' times changes nothing.)
        """
        saved = [(saved_steps(p), p == self.final, p) for p in (self.final, self.checkpoint)]
        saved = [entry for entry in saved if entry[2].is_file()]
        if any(steps is None for steps, _, _ in saved):
            return max((p for *_, p in saved), key=lambda p: p.stat().st_mtime_ns)
        return max(saved, default=(0, False, None))[2]

    def trained_steps(self) -> int:
        """Environment steps the final agent was trained for; without a readable agent, the
        steps its curve.json records (0 without either)."""
        steps = saved_steps(self.final)
        if steps is not None:
            return steps
        try:
            return int(self.read_curve()["trained_steps"])
        except (ValueError, KeyError, TypeError):
            return 0

    def write_curve(self, trained_steps: int, tag: str = TAG) -> None:
        """Write curve.json from the run's TensorBoard logs (atomically): the ``tag`` curve
        whole, and under "diagnostics" each of :data:`agents.DIAGNOSTIC_TAGS` and the action
        shares, thinned to about :data:`DIAGNOSTIC_POINTS` points."""
        series = read_scalar_tags(self.tensorboard, lambda name: name == tag or _diagnostic(name))
        steps, values = series.pop(tag, (np.zeros(0, dtype=np.int64), np.zeros(0)))
        record = {
            "tag": tag,
            "trained_steps": int(trained_steps),
            "train_seconds": _rounded(training_seconds(self.tensorboard)),
            "steps": steps.tolist(),
            "values": [round(v, 3) for v in values.tolist()],
            "diagnostics": {
                name: _thinned(*series[name], DIAGNOSTIC_POINTS)
                for name in sorted(series)
                if len(series[name][0])
            },
        }
        with atomic_path(self.curve) as tmp:
            tmp.write_text(json.dumps(record) + "\n")

    def logged_since_curve(self) -> bool:
        """Whether TensorBoard logged after curve.json was written (or there is none)."""
        if not self.curve.is_file():
            return True
        made = self.curve.stat().st_mtime_ns
        return any(p.stat().st_mtime_ns > made for p in self.tensorboard.glob("events.out.*"))

    def read_curve(self) -> dict[str, Any]:
        """curve.json as a dict; ValueError naming the file if it is missing or malformed."""
        try:
            record = json.loads(self.curve.read_text())
            steps, values = record["steps"], record["values"]
            if not (isinstance(steps, list) and isinstance(values, list)):
                raise TypeError("steps and values must be lists")
            if len(steps) != len(values):
                raise ValueError(f"{len(steps)} steps but {len(values)} values")
            _check_curve_points(steps, values)
            seconds = record.get("train_seconds")
            if seconds is not None and (isinstance(seconds, bool) or seconds < 0):
                raise TypeError(f"train_seconds must be a number of seconds, not {seconds!r}")
            return record
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as err:
            raise ValueError(f"{self.curve} is unreadable ({err}); restore or remove it") from None

    def read_settings(self) -> dict[str, Any]:
        """run.json as a dict; ValueError naming the file if it is unreadable or not a dict."""
        if self.settings.is_dir():
            raise ValueError(f"{self.settings} is a folder, not a run's settings; remove it")
        try:
            settings = json.loads(self.settings.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as err:
            raise ValueError(
                f"{self.settings} is unreadable ({err}); restore or remove it"
            ) from None
        if not isinstance(settings, dict) or "env" not in settings:
            raise ValueError(f"{self.settings} is not a run's settings (no env); restore it")
        for key, kind in SETTING_TYPES.items():
            value = settings.get(key)
            if value is None and key not in ("env", "extractor"):
                continue
            if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
                raise ValueError(
                    f"{self.settings}: {key!r} is {value!r}, expected a {kind.__name__}; "
                    "restore the file or remove the run"
                )
        return settings

    def write_settings(self, settings: dict[str, Any]) -> None:
        with atomic_path(self.settings) as tmp:
            tmp.write_text(json.dumps(settings, indent=2) + "\n")


#: the types of the run.json entries that the commands read
SETTING_TYPES: dict[str, type] = {
    "env": str,
    "extractor": str,
    "algorithm": str,
    "model": str,
    "seed": int,
    "n_envs": int,
    "ppo": dict,
    "precompute_features": bool,
}


def saved_steps(agent: Path) -> int | None:
    """The environment steps an SB3 zip's agent was trained for (its ``num_timesteps``);
    None if the file is missing or not a readable SB3 zip."""
    try:
        with zipfile.ZipFile(agent) as zf:
            steps = json.loads(zf.read("data")).get("num_timesteps", 0)
        return int(steps)
    except (OSError, KeyError, ValueError, TypeError, AttributeError, zipfile.BadZipFile):
        return None  # AttributeError: "data" not an object; TypeError: no whole number


def resolve_agent(target: Path) -> tuple[Path, RunFiles]:
    """The SB3 zip that ``target`` (a run directory or a zip) names, and the run it is in.

    A run directory gives its latest model (final or checkpoint). Raises FileNotFoundError
    naming what is missing, ValueError for a file that is not a zip.
    """
    run = RunFiles(target if target.is_dir() else target.parent)
    if target.is_dir():
        model = run.latest_model()
        holder = claim_run(run.root).holder() if model is None else None
        if holder is not None:
            raise FileNotFoundError(
                f"{target} is still training (pid {holder.get('pid', '?')} on "
                f"{holder.get('host', '?')}) and has saved no checkpoint yet: evaluate it with "
                "--checkpoint once it has, or when the training ends"
            )
        if model is None:
            raise FileNotFoundError(f"{target} holds no model.zip or checkpoint.zip")
        return model, run
    if target.is_file():
        if not _is_sb3_zip(target):
            raise ValueError(
                f"{target} is not a Stable-Baselines3 agent (.zip): name a run folder or the "
                "model.zip / checkpoint.zip that experiments.train wrote"
            )
        return target, run
    raise FileNotFoundError(f"no run directory or SB3 model file at {target}")


def check_writable(folder: Path, *files: Path, fix: str) -> None:
    """ValueError naming the path and ``fix`` unless ``folder`` takes new files and each of
    ``files`` that exists can be replaced (an immutable file cannot, though its folder is
    writable)."""
    path = folder
    try:
        tempfile.TemporaryFile(dir=folder).close()
        for path in files:
            if path.is_file():
                open(path, "ab").close()
    except OSError as err:
        raise ValueError(f"{path} cannot be written ({err.strerror}): {fix}") from None


def _is_sb3_zip(path: Path) -> bool:
    """Whether ``path`` is a zip holding SB3's ``data`` member (a torch .pt is a zip too)."""
    try:
        with zipfile.ZipFile(path) as archive:
            return "data" in archive.namelist()
    except (zipfile.BadZipFile, OSError):
        return False


def load_agent(path: Path, cls: Any = None, algorithm: str | None = None, **kwargs: Any) -> Any:
    """``cls.load(path, **kwargs)``; by default ``cls`` is the class of the algorithm whose
    policy the zip holds (:func:`agents.saved_algorithm`: PPO for SB3's own policies).

    Args:
        algorithm: the ``--algo`` a run's run.json records (None: not known); a zip of
            another algorithm's agent raises ValueError naming both.

    A file that is not an SB3 agent raises ValueError naming it; an algorithm whose package is
    missing, :class:`agents.AlgorithmUnavailable` (a ValueError) naming its install command.
    """
    from agents import algorithm_named, saved_algorithm
    from torch_sfa.io import ModelFileError

    saved = saved_algorithm(path)
    if algorithm is not None and saved is not None and saved.name != algorithm:
        raise ValueError(
            f"{path} holds a {saved.title} agent, but its run.json records --algo {algorithm}: "
            "restore the run's own agent file"
        )
    expected = saved or algorithm_named(algorithm)
    cls = cls or expected.cls
    try:
        return cls.load(path, **kwargs)
    except (OSError, MemoryError, ModelFileError):  # these name their file and cause
        raise
    except Exception as err:  # SB3 fails with AssertionError, KeyError, BadZipFile, ...
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise NotAnAgentError(
            f"{path} is not a Stable-Baselines3 {expected.title} agent ({reason}); pass a run "
            "folder or the model.zip / checkpoint.zip that experiments.train wrote",
            reason,
        ) from None


def load_run_agent(path: Path, settings: dict[str, Any], **kwargs: Any) -> Any:
    """:func:`load_agent` for an agent of a run whose run.json holds ``settings``: ValueError
    when it is a pixel agent whose features extractor is not the one the run's kind makes
    (a model.zip or checkpoint.zip copied in from another run)."""
    from experiments.registry import recipe

    agent = load_agent(path, algorithm=settings.get("algorithm"), **kwargs)
    if "extractor" not in settings or len(agent.observation_space.shape) != 3:
        return agent  # not a run's agent, or a checkpoint that acts on features
    kind = recipe(settings["extractor"])
    expected = kind.agent_extractor(kind.options_class.from_record(settings))
    found = type(agent.policy.features_extractor)
    if expected is not None and found is not expected:
        raise ValueError(
            f"{path} holds an agent with a {found.__name__} features extractor, but its "
            f"run.json records the {kind.name} extractor ({expected.__name__}): it is another "
            "run's agent; restore this run's own agent file"
        )
    return agent


def _check_curve_points(steps: list, values: list) -> None:
    """TypeError/ValueError naming the first step that is not a whole count at or after the
    one before it, or the first episode length that is not a finite number."""
    previous = 0
    for i, (step, value) in enumerate(zip(steps, values, strict=True)):
        if isinstance(step, bool) or not isinstance(step, int) or step < previous:
            raise ValueError(f"steps[{i}] = {step!r} is not a step count after {previous}")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"values[{i}] = {value!r} is not a number")
        if not math.isfinite(value):
            raise ValueError(f"values[{i}] (at step {step}) is {value}")
        previous = step


class NotAnAgentError(ValueError):
    """A file that SB3 cannot load as an agent; ``reason`` is SB3's own first line."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


class ClaimedError(RuntimeError):
    """Another process is writing the same output; the message names it."""


class Claim:
    """An exclusive claim on an output, held with ``flock`` on ``lock_file`` while in use.

    ``what`` names the output in the refusal ("run folder runs/x"). The kernel drops the claim
    when the holding process ends, however it ends, so the claim of a killed process is taken
    over by the next one (``took_over`` then holds what the file said of it). While held, the
    file names the holder (host, pid, start, command). (``flock`` on a network file system may
    only exclude processes of one host.)
    """

    def __init__(self, lock_file: Path, what: str) -> None:
        self.path, self.what = Path(lock_file), what
        self.took_over: dict[str, Any] | None = None
        self._file: Any = None

    def acquire(self) -> Claim:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(self.path, "a+")  # noqa: SIM115  (held open while the claim is)
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = _parse_json(handle.read())
            handle.close()
            raise ClaimedError(
                f"{self.what} is being written by another process (pid "
                f"{holder.get('pid', '?')} on {holder.get('host', '?')}, started "
                f"{holder.get('started', '?')}: {holder.get('command', '?')}); wait for it "
                "to end or stop it"
            ) from None
        handle.seek(0)
        self.took_over = _parse_json(handle.read()) or None
        handle.seek(0)
        handle.truncate()
        me = {
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S"),
            "command": shlex.join(sys.argv),
        }
        json.dump(me, handle)
        handle.flush()
        self._file = handle
        return self

    def holder(self) -> dict[str, Any] | None:
        """What the process that holds the claim now wrote of itself (host, pid, start,
        command), or None when nobody holds it; takes nothing and writes nothing."""
        try:
            handle = open(self.path)  # noqa: SIM115  (flock needs only a descriptor)
        except FileNotFoundError:
            return None
        with handle:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return _parse_json(handle.read())
            fcntl.flock(handle, fcntl.LOCK_UN)
            return None

    def release(self) -> None:
        if self._file is not None:
            self._file.seek(0)
            self._file.truncate()  # a claim left in the file would read as a killed one's
            self._file.close()  # closing drops the flock
            self._file = None

    def __enter__(self) -> Claim:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def _parse_json(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except ValueError:
        return {}
    return value if isinstance(value, dict) else {}


def claim_run(run_dir: Path) -> Claim:
    """The claim a training run holds on its folder."""
    return Claim(Path(run_dir) / ".claim", f"run folder {run_dir}")


def claim_file(path: Path) -> Claim:
    """The claim held on an output file while it is made (``.<name>.claim`` beside it)."""
    path = Path(path)
    return Claim(path.with_name(f".{path.name}.claim"), str(path))


@contextmanager
def writing(
    out: Path, parser: argparse.ArgumentParser, replace: bool | None = None
) -> Iterator[None]:
    """Hold the claim on ``out`` while the body makes it, for a command's output file.

    A claim held by another process, a place that cannot be written, an existing ``out``
    when ``replace`` is False (the command's ``--overwrite`` was not given; None: the body
    updates ``out`` in place), or a ValueError from the body end the command with
    ``parser.error`` (one line naming the problem).
    """
    try:
        claim = claim_file(out).acquire()
    except ClaimedError as err:
        parser.error(str(err))
    except OSError as err:
        parser.error(f"cannot write {out}: {err}")
    if replace is False and out.exists():
        claim.release()
        parser.error(f"{out} exists: pass --overwrite to replace it")
    try:
        yield
    except ValueError as err:
        parser.error(str(err))
    except KeyboardInterrupt:
        parser.exit(130, f"{parser.prog}: interrupted; {out} was not written\n")
    except OSError as err:
        full = err.errno in (errno.ENOSPC, errno.EDQUOT)
        parser.error(
            f"the disk of {out.parent} is full; free space or write elsewhere ({out} was not "
            "written)"
            if full
            else f"cannot write {out}: {err}"
        )
    finally:
        claim.release()


@contextmanager
def atomic_folder(out: Path) -> Iterator[Path]:
    """A fresh sibling folder to fill, renamed to ``out`` when the body succeeds (an earlier
    ``out`` is moved aside first and then removed) and removed when it fails or is killed by
    a signal Python sees, so ``out`` holds the old result or the new one, never a mix."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)  # as mkdir makes folders, not mkdtemp's private 0700
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
        os.replace(out, old / out.name)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
        if old.exists():  # e.g. an immutable file in the earlier output
            left = f"warning: the earlier {out} could not be removed: it is in {old}"
            print(left, file=sys.stderr)


def default_run_dir(env_id: str, extractor: str, seed: int, root: Path = Path("runs")) -> Path:
    """``runs/StarMazeArm_hsfa_s0``: where a run goes unless told otherwise."""
    return root / run_name(env_id, extractor, seed)


@dataclass(frozen=True)
class Run:
    """One training run and its logged curve.

    Attributes:
        env: short environment name ("StarMazeArm").
        extractor: "hsfa", "pca", "naturecnn", ...
        seed: the run's seed.
        path: the run directory.
        steps: (P,) environment steps at which ``TAG`` was logged, ascending.
        values: (P,) the logged mean episode lengths.
        rollout: how each update's 128 steps were collected: :data:`DEFAULT_ROLLOUT`
            ("16x8", 16 environments x 8 steps), "paper-exact" (1 x 128), or "NxS"; "" when
            the run has no run.json.
        variant: the agent's own settings where they are not the defaults (e.g. "no
            alignment" for an online hSFA, see :func:`variant_label`).
        train_seconds: the time its training took (:func:`training_seconds`), or None when
            neither its logs nor its curve.json hold it.
        machines: the CPUs it trained on (run.json's ``machines``, as
            ``experiments.cli.machine.cpu_model`` names them; a resumed run may add one),
            empty when not recorded.
    """

    env: str
    extractor: str
    seed: int
    path: Path
    steps: np.ndarray
    values: np.ndarray
    rollout: str = ""
    variant: str = ""
    train_seconds: float | None = None
    machines: tuple[str, ...] = ()

    @property
    def n_envs(self) -> int:
        """The environments it stepped, from :attr:`rollout` (1 when not recorded)."""
        head = self.rollout.partition("x")[0]
        return int(head) if head.isdigit() else 1

    @property
    def final(self) -> float:
        return float(self.values[-1])

    @property
    def agent(self) -> str:
        """The row this run belongs to: the extractor, with a rollout other than the default
        and its variant."""
        parts = [self.extractor]
        if self.rollout not in ("", DEFAULT_ROLLOUT):
            parts.append(self.rollout)
        return ", ".join([*parts, *([self.variant] if self.variant else [])])


def recorded_machines(settings: dict[str, Any]) -> list[str]:
    """The CPUs run.json's ``machines`` names (one string or a list of them; anything else
    in it is not a machine's name and is left out)."""
    machines = settings.get("machines")
    if isinstance(machines, str):
        return [machines]
    return [m for m in machines if isinstance(m, str)] if isinstance(machines, list) else []


def rollout_label(settings: dict[str, Any]) -> str:
    """ "paper-exact" for one environment x 128 steps, else "<n_envs>x<n_steps>" (run.json)."""
    n_envs, n_steps = settings.get("n_envs", 1), settings.get("ppo", {}).get("n_steps", 128)
    return "paper-exact" if (n_envs, n_steps) == (1, 128) else f"{n_envs}x{n_steps}"


def variant_label(settings: dict[str, Any]) -> str:
    """The agent settings of run.json that differ from their defaults, as a row label:
    "no alignment, fits at 20k" for an online hSFA, "slowness 0.1, head of 8" for NatureCNN
    + slowness, "RecurrentPPO" for a run of --algo recurrent-ppo, "" for the defaults."""
    from agents import ALGORITHMS, DEFAULT_ALGORITHM, PAPER_PPO_KWARGS, RECIPES

    kind = RECIPES.get(settings.get("extractor"))
    parts = [] if kind is None else kind.options_class.from_record(settings).describe()
    algorithm = settings.get("algorithm") or DEFAULT_ALGORITHM
    if algorithm != DEFAULT_ALGORITHM:
        parts.insert(0, ALGORITHMS[algorithm].title if algorithm in ALGORITHMS else algorithm)
    ppo = settings.get("ppo") if isinstance(settings.get("ppo"), dict) else {}
    # recorded PPO settings without a key are from runs that had the paper's (and SB3's)
    defaults = _rollout_defaults(settings)
    ent_coef = ppo.get("ent_coef", PAPER_PPO_KWARGS["ent_coef"]) if ppo else None
    if isinstance(ent_coef, (int, float)) and ent_coef != defaults["ent_coef"]:
        parts.append(f"entropy {ent_coef:g}")
    if settings.get("value_init") == "zero":
        parts.append("value head from zero")
    floor = ppo.get("advantage_floor")
    if isinstance(floor, (int, float)):
        parts.append(f"advantage floor {floor:g}")
    else:
        normalized = ppo.get("normalize_advantage", True) if ppo else None
        if normalized is not None and normalized != defaults["normalize_advantage"]:
            parts.append("advantage norm" if normalized else "no advantage norm")
    return ", ".join(parts)


def _rollout_defaults(settings: dict[str, Any]) -> dict[str, Any]:
    """The PPO settings a run's rollout has by default (run.json's n_envs)."""
    from agents import Rollout

    return Rollout.ppo_defaults(settings.get("n_envs", 1))


def _diagnostic(tag: str) -> bool:
    """Whether a TensorBoard tag is one that curve.json keeps for diagnosis."""
    from agents.diagnostics import ACTION_TAG, DIAGNOSTIC_TAGS

    return tag in DIAGNOSTIC_TAGS or tag.startswith(ACTION_TAG)


def _no_purge_warnings(record: logging.LogRecord) -> bool:
    return "Purging expired events" not in record.getMessage()


def read_scalars(tb_dir: Path, tag: str = TAG) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of one scalar tag from all event files in ``tb_dir``, by step.

    Several event files (a resumed run) are merged; where a step was logged twice the later
    value wins. Returns empty arrays if the tag was never logged.
    """
    empty = np.zeros(0, dtype=np.int64), np.zeros(0)
    return read_scalar_tags(tb_dir, lambda name: name == tag).get(tag, empty)


def read_scalar_tags(
    tb_dir: Path, wanted: Callable[[str], bool]
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{tag: (steps, values)} of every logged scalar tag for which ``wanted(tag)`` holds, read
    in one pass; merged over event files as :func:`read_scalars` does."""
    from tensorboard.backend.event_processing.event_accumulator import (
        SCALARS,
        EventAccumulator,
    )

    accumulator = EventAccumulator(str(tb_dir), size_guidance={SCALARS: 0})
    log = logging.getLogger("tensorboard")
    log.addFilter(_no_purge_warnings)  # every resume purges: not a warning each time
    try:
        accumulator.Reload()
    finally:
        log.removeFilter(_no_purge_warnings)
    series = {}
    for tag in filter(wanted, accumulator.Tags()[SCALARS]):
        by_step = {event.step: event.value for event in accumulator.Scalars(tag)}
        steps = np.array(sorted(by_step), dtype=np.int64)
        series[tag] = steps, np.array([by_step[s] for s in steps], dtype=np.float64)
    return series


def _thinned(steps: np.ndarray, values: np.ndarray, points: int) -> dict[str, list]:
    """Every k-th of (steps, values) and the last, at most about ``points`` of them."""
    keep = np.unique(
        np.r_[np.arange(0, len(steps), max(1, -(-len(steps) // points))), -1 % len(steps)]
    )
    return {"steps": steps[keep].tolist(), "values": [round(float(v), 5) for v in values[keep]]}


def training_seconds(tb_dir: Path) -> float | None:
    """Seconds of training that the TensorBoard logs in ``tb_dir`` span, or None if no
    session logged twice.

    Each training session (a run, each resume of it) writes its own event files, so the sum
    over files of the time from their first to their last logged value is the training time
    without the pauses between sessions (less each session's start-up before its first log).
    What a resumed run's purge dropped (the steps after the checkpoint it went back to) is not
    counted, as it is not in the curve.
    """
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
    from tensorboard.compat.proto.event_pb2 import SessionLog

    kept: list[tuple[int, int, float]] = []  # (file, step, wall time) of each logged value
    files = sorted(Path(tb_dir).glob("events.out.tfevents.*"))  # by creation time
    for i, path in enumerate(files):
        for event in EventFileLoader(str(path)).Load():
            if event.HasField("session_log") and event.session_log.status == SessionLog.START:
                kept = [k for k in kept if k[1] < event.step]  # SummaryWriter(purge_step=...)
            elif event.HasField("summary"):
                kept.append((i, event.step, event.wall_time))
    spans = []
    for i in range(len(files)):
        times = [t for f, _, t in kept if f == i]
        if len(times) > 1:
            spans.append(max(times) - min(times))
    return sum(spans) if spans else None


def _rounded(seconds: float | None) -> float | None:
    return None if seconds is None else round(seconds, 1)


def _identify(run_dir: Path) -> tuple[str, str, int, str, str, tuple[str, ...]] | None:
    """(env, extractor, seed, rollout, variant, machines) from run.json, or from the folder's
    name."""
    files = RunFiles(run_dir)
    if files.settings.exists():
        saved = files.read_settings()
        if isinstance(saved.get("seed"), bool) or not isinstance(saved.get("seed"), int):
            raise ValueError(
                f"{files.settings}: 'seed' is {saved.get('seed')!r}, expected a whole number; "
                "restore the file or remove the run"
            )
        env, extractor = short_name(saved["env"]), saved["extractor"]
        machines = tuple(recorded_machines(saved))
        return env, extractor, saved["seed"], rollout_label(saved), variant_label(saved), machines
    parsed = parse_run_name(run_dir.name)
    return None if parsed is None else (*parsed, "", "", ())


def _kept_curve(run_dir: Path) -> tuple[np.ndarray, np.ndarray, float | None]:
    """A run's curve.json: steps, values and training seconds (None in curve.json files
    from before it was kept)."""
    curve = RunFiles(run_dir).read_curve()
    steps = np.asarray(curve["steps"], dtype=np.int64)
    return steps, np.asarray(curve["values"], dtype=np.float64), curve.get("train_seconds")


def _longer(
    steps: np.ndarray, values: np.ndarray, seconds: float | None, run_dir: Path
) -> tuple[np.ndarray, np.ndarray, float | None]:
    """The logged curve, or the run's readable curve.json where that reaches further (its
    TensorBoard file was emptied or cut short)."""
    try:
        kept = _kept_curve(run_dir)
    except ValueError:
        return steps, values, seconds
    if len(kept[0]) and (not len(steps) or kept[0][-1] > steps[-1]):
        return kept
    return steps, values, seconds


def find_runs(
    root: Path, tag: str = TAG, extractors: Collection[str] | None = None
) -> tuple[list[Run], list[str]]:
    """Every run in ``root`` that logged ``tag``; returns ``(runs, skipped)``.

    A run is a folder directly inside ``root`` with TensorBoard event files in it or in its
    ``tb/`` (where ``experiments.train`` logs), or, for the default tag, a curve.json and a
    run.json (a run kept without its logs); deeper folders (``runs/small/...``) are other
    studies and are not read. ``skipped`` explains each folder that could not be used.
    With ``extractors``, only runs of those extractors are read (and explained when skipped).
    """
    if not root.is_dir():
        raise FileNotFoundError(f"no run folder at {root}: train with python -m experiments.train")
    events = [*root.glob("*/events.out.tfevents.*"), *root.glob("*/tb/events.out.tfevents.*")]
    sources: list[tuple[Path | None, Path]] = []  # (TensorBoard folder or None, run folder)
    for tb_dir in sorted({p.parent for p in events}):
        in_run = tb_dir.name == "tb" or (tb_dir.parent / "run.json").is_file()
        sources.append((tb_dir, tb_dir.parent if in_run else tb_dir))
    if tag == TAG:  # runs kept as run.json + curve.json, without their logs
        logged = {run_dir for _, run_dir in sources}
        kept = {p.parent for p in root.glob("*/curve.json")} - logged
        sources += [(None, run_dir) for run_dir in kept if (run_dir / "run.json").is_file()]
    runs, skipped = [], []
    for tb_dir, run_dir in sorted(sources, key=lambda s: s[1]):
        try:
            identity = _identify(run_dir)
            if extractors is not None and identity is not None and identity[1] not in extractors:
                continue
            if tb_dir is None:
                steps, values, seconds = _kept_curve(run_dir)
            else:
                steps, values = read_scalars(tb_dir, tag)
                files = RunFiles(run_dir)
                kept = tb_dir == files.tensorboard and files.curve.is_file()
                if kept and not files.logged_since_curve():
                    seconds = files.read_curve().get("train_seconds")  # computed at its end
                else:
                    seconds = training_seconds(tb_dir)
                if kept and tag == TAG:  # logs emptied or cut short: the curve kept at the end
                    steps, values, seconds = _longer(steps, values, seconds, run_dir)
        except ValueError as err:  # read_settings/read_curve name the file and the problem
            skipped.append(str(err))
            continue
        except OSError as err:
            skipped.append(f"{run_dir}: unreadable run.json ({err})")
            continue
        if identity is None:
            skipped.append(f"{run_dir}: name is not <Env>_<extractor>_s<seed> and no run.json")
            continue
        if len(steps) == 0:
            skipped.append(f"{run_dir}: no {tag} logged yet")
            continue
        env, extractor, seed, rollout, variant, machines = identity
        runs.append(
            Run(env, extractor, seed, run_dir, steps, values, rollout, variant, seconds,
                machines=machines)
        )  # fmt: skip
    return runs, skipped
