"""Fitting SFA while the data arrives: a window of parallel videos, and aligning refits.

    window = VideoWindow(capacity=80_000, n_streams=16)
    window.add(frames, episode_starts)        # (16, H, W, C) uint8 and (16,) bool, each step
    hsfa = HSFA.paper().fit(window, progress=False)   # the window is a re-iterable video
    rotation = orthogonal_alignment(new_features, old_features)

Parallel environments deliver one frame of every stream per step. :class:`VideoWindow`
keeps the latest frames of each stream and gives them back stream by stream, each in time
order, with an episode start at every stream's first kept frame, so that no temporal
difference is taken between two streams or across the window's cut.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .checks import check_count, episode_start_mask

__all__ = ["VideoWindow", "orthogonal_alignment"]


class VideoWindow:
    """The latest ``capacity // n_streams`` frames of each of ``n_streams`` parallel videos.

    Iterating yields ``(frames, episode_starts)`` chunks of at most ``batch_size`` frames:
    stream 0's frames oldest first, then stream 1's, and so on; the chunks continue each other
    (as :meth:`torch_sfa.HSFA.fit` reads them), with an episode start at each stream's first
    frame. Frames are kept as they come (e.g. uint8, channels last).

    Args:
        capacity: frames kept in all (at least ``n_streams``).
        n_streams: parallel videos, e.g. a VecEnv's environments.
        batch_size: frames per chunk when iterated.

    Shape:
        :meth:`add` takes (n_streams, *frame_shape) frames and (n_streams,) episode starts.
    """

    def __init__(self, capacity: int, n_streams: int, batch_size: int = 256) -> None:
        self.n_streams = check_count(n_streams, "n_streams")
        self.length = check_count(capacity, "capacity") // self.n_streams
        if self.length < 1:
            raise ValueError(f"capacity={capacity} is less than one frame per stream")
        self.batch_size = check_count(batch_size, "batch_size")
        self.frames: np.ndarray | None = None  # (n_streams, length, *frame_shape), on first add
        self.starts = np.zeros((self.n_streams, self.length), dtype=bool)
        self.added = 0  # steps added (each one frame per stream)

    def __len__(self) -> int:
        return min(self.added, self.length) * self.n_streams

    def add(self, frames: Any, episode_starts: Any) -> None:
        """Append one frame per stream; ``episode_starts[i]``: stream i's frame begins an
        episode."""
        frames = np.asarray(frames)
        if frames.ndim < 2 or frames.shape[0] != self.n_streams:
            raise ValueError(
                f"expected ({self.n_streams}, ...) frames, one per stream, got {frames.shape}"
            )
        if self.frames is None:
            self.frames = np.empty((self.n_streams, self.length, *frames.shape[1:]), frames.dtype)
        elif frames.shape[1:] != self.frames.shape[2:]:
            raise ValueError(
                f"frames of shape {frames.shape[1:]}, expected {self.frames.shape[2:]}"
            )
        starts = episode_start_mask(episode_starts, self.n_streams)
        slot = self.added % self.length
        self.frames[:, slot] = frames
        self.starts[:, slot] = starts.numpy()
        self.added += 1

    def _order(self) -> np.ndarray:
        """Slots of the kept frames, oldest first."""
        kept = min(self.added, self.length)
        return (np.arange(kept) + self.added - kept) % self.length

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        if self.frames is None:
            return
        order = self._order()
        for stream in range(self.n_streams):
            starts = self.starts[stream, order]
            starts[0] = True
            for i in range(0, len(order), self.batch_size):
                slots = order[i : i + self.batch_size]
                yield self.frames[stream, slots], starts[i : i + self.batch_size]

    def latest(self, n: int) -> np.ndarray:
        """About the ``n`` most recent frames, the same number from each stream (at least
        one each; fewer if fewer are kept): (m, *frame_shape)."""
        if self.frames is None:
            raise ValueError("the window is empty")
        order = self._order()[-max(1, n // self.n_streams) :]
        return self.frames[:, order].reshape(-1, *self.frames.shape[2:])

    def state(self) -> dict[str, Any]:
        """Arrays and counters that :meth:`from_state` restores (for checkpoints).

        The arrays are views of the ring buffer, in slot order (``slots``), not copies.
        """
        kept = min(self.added, self.length)  # before the ring wraps, slots 0..kept-1 are used
        return {
            "frames": None if self.frames is None else self.frames[:, :kept],
            "starts": self.starts[:, :kept],
            "slots": np.arange(kept),
            "added": self.added,
            "capacity": self.length * self.n_streams,
            "n_streams": self.n_streams,
        }

    @classmethod
    def from_state(cls, state: dict[str, Any], batch_size: int = 256) -> VideoWindow:
        """The window that :meth:`state` described (a state without ``slots`` lists its
        frames oldest first)."""
        window = cls(int(state["capacity"]), int(state["n_streams"]), batch_size)
        window.added = int(state["added"])
        frames = state["frames"]
        slots = state.get("slots")
        slots = window._order() if slots is None else np.asarray(slots)
        if frames is not None:
            kept = min(window.added, window.length)
            if frames.shape[:2] != (window.n_streams, len(slots)) or not np.array_equal(
                np.sort(slots), np.arange(kept)
            ):
                raise ValueError(
                    f"a window state with frames {frames.shape} does not match its counters "
                    f"({window.n_streams} streams, {len(slots)} kept); the file is damaged"
                )
            window.frames = np.empty(
                (window.n_streams, window.length, *frames.shape[2:]), frames.dtype
            )
            window.frames[:, slots] = frames
            window.starts[:, slots] = state["starts"]
        return window


def orthogonal_alignment(source: Tensor, target: Tensor) -> Tensor:
    """The rotation ``R`` (orthogonal (F, F)) that minimises ``||source @ R - target||``.

    The orthogonal Procrustes solution ``R = U V^T`` for ``source^T target = U S V^T``: it
    maps refitted slow features onto the ones a policy learnt on while keeping them
    decorrelated and of unit variance.

    Shape:
        source, target: (N, F) features of the same N inputs.
    """
    if source.ndim != 2 or source.shape != target.shape:
        raise ValueError(
            f"expected two (N, F) feature matrices of one shape, got {tuple(source.shape)} and "
            f"{tuple(target.shape)}"
        )
    for name, features in (("source", source), ("target", target)):
        if not torch.isfinite(features).all():
            raise ValueError(f"{name} features hold NaN or inf: align finite features only")
    cross = source.double().T @ target.double()
    u, _, vh = torch.linalg.svd(cross)
    return (u @ vh).to(source.dtype)
