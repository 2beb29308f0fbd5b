"""Training callbacks: a tqdm progress bar, atomic periodic checkpoints, and a stop on Ctrl-C or
SIGTERM that saves one more checkpoint first."""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback
from tqdm.auto import tqdm

from torch_sfa.io import atomic_path

__all__ = ["AtomicCheckpoint", "GracefulStop", "ProgressBar", "StoppedNow", "signals_held"]


@contextmanager
def signals_held() -> Iterator[None]:
    """Hold back SIGINT and SIGTERM while the body runs, then deliver them.

    For saves of several files that must match each other (a checkpoint and the state beside
    it): a Ctrl-C or SIGTERM during the save takes effect once the save is complete. Outside
    the main thread (where Python cannot set handlers) nothing is held.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    held = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, lambda signum, _: caught.append(signum)) for s in held}
    try:
        yield
    finally:
        _restore(previous)
        for signum in dict.fromkeys(caught):
            signal.raise_signal(signum)


def _restore(previous: dict[int, object]) -> None:
    """Put back the handlers ``signal.signal`` returned (None, one not set from Python: default)."""
    for signum, handler in previous.items():
        signal.signal(signum, handler if handler is not None else signal.SIG_DFL)


class StoppedNow(KeyboardInterrupt):
    """A second Ctrl-C or SIGTERM while a :class:`GracefulStop` waited for a step boundary."""


class GracefulStop:
    """While active (``with stop:``), the first SIGINT, SIGTERM or SIGHUP (the terminal
    closed) asks training to stop.

    The request is kept in :attr:`requested` (the signal's name) and announced on stderr;
    :class:`AtomicCheckpoint` then writes a checkpoint at the next environment step and ends
    ``learn``, so a stopped run resumes where it was instead of at its last periodic
    checkpoint. A second signal raises :class:`StoppedNow` at once (what was done since the
    last checkpoint is lost). The previous handlers are restored on exit. Main thread only.
    """

    def __init__(self) -> None:
        self.requested: str | None = None
        self._previous: dict[int, object] = {}

    def __enter__(self) -> GracefulStop:
        self.requested = None
        self._previous = {
            s: signal.signal(s, self._handle)
            for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
        }
        return self

    def __exit__(self, *exc: object) -> None:
        _restore(self._previous)

    def _handle(self, signum: int, frame: object) -> None:
        name = signal.Signals(signum).name
        if self.requested is not None:
            raise StoppedNow(f"the process got {self.requested}, then {name}")
        self.requested = name
        print(
            f"\n{name}: stopping after this step to save a checkpoint there "
            "(once more to stop at once, losing the steps since the last checkpoint)",
            file=sys.stderr,
            flush=True,
        )


class ProgressBar(BaseCallback):
    """Environment steps done out of the run's total, counting from a resumed step."""

    def _on_training_start(self) -> None:
        # learn() has already added the steps done before to total_timesteps
        self.bar = tqdm(
            total=self.locals["total_timesteps"],
            initial=self.model.num_timesteps,
            unit="step",
            dynamic_ncols=True,
        )

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


class AtomicCheckpoint(BaseCallback):
    """Save the model to ``path`` every ``every`` environment steps, atomically.

    Periodic saves happen between a training update and the next rollout, so a resumed run
    loses no collected experience. The file at ``path`` is always a complete SB3 zip. ``also``
    is called just before each save, e.g. to save an online hSFA's state beside it; Ctrl-C and
    SIGTERM wait until both are written (:func:`signals_held`). With ``stop``, a stop it
    requested saves at the next environment step and ends training (the rollout under way is
    dropped: at most one rollout's steps, which the resumed run collects afresh).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        every: int,
        also: Callable[[], None] | None = None,
        stop: GracefulStop | None = None,
    ) -> None:
        super().__init__()
        if every < 1:
            raise ValueError(f"checkpoint interval must be positive, got {every}")
        self.path, self.every, self.also, self.stop = Path(path), every, also, stop

    def _on_training_start(self) -> None:
        self.next_save = (self.model.num_timesteps // self.every + 1) * self.every

    def _save(self) -> None:
        with signals_held():  # the state beside the model and the model, or neither
            if self.also is not None:  # state that lives outside the model, saved first
                self.also()
            with atomic_path(self.path) as tmp:
                self.model.save(tmp)
        self.next_save = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= self.next_save:
            self._save()

    def _on_step(self) -> bool:
        if self.stop is not None and self.stop.requested is not None:
            self._save()
            return False
        return True


#: the scalars the TensorBoard HParams tab shows beside each run's settings: the training
#: mean episode length and (written by experiments.evaluate) the evaluation's mean
HPARAM_METRICS = ("rollout/ep_len_mean", "eval/mean_episode_length")


def flat_hparams(settings: dict, prefix: str = "") -> dict[str, bool | int | float | str]:
    """``settings`` as HParams values: nested dicts flattened to "ppo/ent_coef", values other
    than bool, int, float and str written as strings."""
    flat: dict[str, bool | int | float | str] = {}
    for key, value in settings.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat |= flat_hparams(value, f"{name}/")
        else:
            flat[name] = value if isinstance(value, bool | int | float | str) else str(value)
    return flat


class HParamsLogger(BaseCallback):
    """Logs a new run's settings as TensorBoard HParams when its training starts, with
    :data:`HPARAM_METRICS` as the metrics the HParams tab shows for it (a resumed run logged
    them in its first session)."""

    def __init__(self, hparams: dict) -> None:
        super().__init__()
        self.hparams = flat_hparams(hparams)

    def _on_training_start(self) -> None:
        if self.num_timesteps > 0:
            return
        from stable_baselines3.common.logger import HParam

        metrics = dict.fromkeys(HPARAM_METRICS, 0.0)
        self.logger.record(
            "hparams", HParam(self.hparams, metrics), exclude=("stdout", "log", "json", "csv")
        )

    def _on_step(self) -> bool:
        return True
