"""Training callbacks: a tqdm progress bar and atomic periodic checkpoints."""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback
from tqdm.auto import tqdm

from torch_sfa.io import atomic_path

__all__ = ["AtomicCheckpoint", "ProgressBar", "signals_held"]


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
        for signum, handler in previous.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)
        for signum in dict.fromkeys(caught):
            signal.raise_signal(signum)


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

    Saves happen between a training update and the next rollout, so a resumed run loses no
    collected experience. The file at ``path`` is always a complete SB3 zip. ``also`` is
    called just before each save, e.g. to save an online hSFA's state beside it; Ctrl-C and
    SIGTERM wait until both are written (:func:`signals_held`).
    """

    def __init__(
        self, path: str | os.PathLike, every: int, also: Callable[[], None] | None = None
    ) -> None:
        super().__init__()
        if every < 1:
            raise ValueError(f"checkpoint interval must be positive, got {every}")
        self.path, self.every, self.also = Path(path), every, also

    def _on_training_start(self) -> None:
        self.next_save = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= self.next_save:
            with signals_held():  # the state beside the model and the model, or neither
                if self.also is not None:  # state that lives outside the model, saved first
                    self.also()
                with atomic_path(self.path) as tmp:
                    self.model.save(tmp)
            self.next_save = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        return True
