"""Input handling for fitting on video: layouts, dtypes, chunking and streaming."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from .checks import (
    check_count,
    check_finite,
    episode_start_mask,
    real_tensor,
    sample_weight_vector,
)

__all__ = ["Chunk", "FrameSource", "to_network_input", "video_frames"]


@dataclass
class Chunk:
    """A time-ordered piece of the training signal.

    Attributes:
        x: (n, C, H, W) float32 on the fitting device.
        episode_starts: (n,) bool; None when the chunk simply continues the previous one.
        sample_weights: (n,) float, or None.
        offset: index of the chunk's first frame in the whole signal (for messages).
    """

    x: Tensor
    episode_starts: Tensor | None
    sample_weights: Tensor | None
    offset: int


def to_network_input(frames: Tensor) -> Tensor:
    """uint8 pixels are scaled to [0, 1]; other dtypes are used as they are, in float32."""
    if frames.dtype == torch.uint8:
        return frames / 255.0  # promotes to float32 in the same kernel
    return frames.float()


def video_frames(frames: Any, input_shape: tuple[int, int, int]) -> Tensor:
    """``frames`` as a (T, C, H, W) tensor (a view of channels-last (T, H, W, C) input, nothing
    copied) of uint8 pixels or floats; ValueError naming the expected shapes otherwise."""
    frames = real_tensor(frames, "frames")
    c, h, w = input_shape
    if frames.ndim == 4 and tuple(frames.shape[1:]) == (h, w, c):
        frames = frames.permute(0, 3, 1, 2)
    elif frames.ndim != 4 or tuple(frames.shape[1:]) != (c, h, w):
        raise ValueError(
            f"frames of shape {tuple(frames.shape)} do not fit this network: expected "
            f"(T, {c}, {h}, {w}) or channels-last (T, {h}, {w}, {c})"
        )
    if not (frames.dtype == torch.uint8 or frames.is_floating_point()):
        raise ValueError(f"frames must be uint8 pixels or floats, got {frames.dtype}")
    return frames


class FrameSource:
    """Re-iterable chunks of (T, C, H, W) frames, accepting the forms ``HSFA.fit`` takes.

    ``frames`` is an array or tensor of shape (T, C, H, W) or channels-last (T, H, W, C) (a
    view; nothing is copied whole), or a re-iterable of such chunks, each optionally a
    ``(frames, episode_starts[, sample_weights])`` tuple. Chunks continue each other unless a
    chunk's ``episode_starts`` marks its first frame.
    """

    def __init__(
        self,
        frames: Any,
        input_shape: tuple[int, int, int],
        episode_starts: Any = None,
        sample_weights: Any = None,
        batch_size: int = 256,
        device: torch.device | str = "cpu",
    ) -> None:
        self.input_shape = tuple(input_shape)
        self.batch_size = check_count(batch_size, "batch_size")
        self.device = torch.device(device)
        self._single = isinstance(frames, Tensor) or hasattr(frames, "__array__")
        if self._single:
            self._parts = [self._validate(frames, episode_starts, sample_weights)]
            self.n_frames: int | None = self._parts[0][0].shape[0]
        else:
            if episode_starts is not None or sample_weights is not None:
                raise ValueError(
                    "with an iterable of chunks, give episode starts and weights inside each "
                    "chunk as (frames, episode_starts[, sample_weights]) tuples"
                )
            if iter(frames) is frames:
                raise TypeError(
                    "frames is a one-shot iterator (e.g. a generator), but fitting reads the "
                    "data several times; pass a list of chunks or an object whose __iter__ "
                    "starts over"
                )
            self._parts, self.n_frames = frames, None

    def _validate(self, frames: Any, starts: Any = None, weights: Any = None) -> tuple:
        frames = video_frames(frames, self.input_shape)
        t = frames.shape[0]
        if starts is not None:
            starts = episode_start_mask(starts, t)
        if weights is not None:
            weights = sample_weight_vector(weights, t)
        return frames, starts, weights

    def __iter__(self) -> Iterator[Chunk]:
        offset = 0
        for part in self._parts:
            if self._single:
                frames, starts, weights = part
            elif isinstance(part, tuple):
                if not 1 <= len(part) <= 3:
                    raise ValueError(
                        f"a chunk tuple is (frames, episode_starts[, sample_weights]), got "
                        f"{len(part)} items"
                    )
                frames, starts, weights = self._validate(*part)
            else:
                frames, starts, weights = self._validate(part, None, None)
            for i in range(0, frames.shape[0], self.batch_size):
                j = i + self.batch_size
                x = to_network_input(frames[i:j].to(self.device, non_blocking=True))
                check_finite(x, "frames", offset + i, "frame", "clean or drop those frames")
                yield Chunk(
                    x.contiguous(),
                    None if starts is None else starts[i:j].to(self.device),
                    None if weights is None else weights[i:j].to(self.device),
                    offset + i,
                )
            offset += frames.shape[0]
        self.n_frames = offset
