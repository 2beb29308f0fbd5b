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

__all__ = ["LAYOUTS", "Chunk", "FrameSource", "to_network_input", "video_frames"]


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


def to_network_input(frames: Tensor, dtype: torch.dtype = torch.float32) -> Tensor:
    """uint8 pixels are scaled to [0, 1]; other dtypes are used as they are, in ``dtype``
    (the network's: float32 unless it was moved with ``.double()``)."""
    if frames.dtype == torch.uint8:
        if dtype == torch.float32:
            return frames / 255.0  # promotes to float32 in the same kernel
        return frames.to(dtype) / 255.0
    return frames.to(dtype)


#: how a (T, 4-D) video's axes are ordered: channels first, as the network takes it, or last
LAYOUTS = ("NCHW", "NHWC")


def video_frames(
    frames: Any, input_shape: tuple[int, int, int], layout: str | None = None
) -> Tensor:
    """``frames`` as a (T, C, H, W) tensor (a view of channels-last (T, H, W, C) input, nothing
    copied) of uint8 pixels or floats; ValueError naming the expected shapes otherwise.

    ``layout`` ("NCHW" or "NHWC") says which the input is; None reads it from the shape, and
    refuses a shape that fits both (C = H = W) rather than guess.
    """
    frames = real_tensor(frames, "frames")
    c, h, w = input_shape
    if layout not in (None, *LAYOUTS):
        raise ValueError(f"layout must be one of {', '.join(LAYOUTS)} or None, got {layout!r}")
    shape = tuple(frames.shape[1:]) if frames.ndim == 4 else None
    fits = {"NCHW": shape == (c, h, w), "NHWC": shape == (h, w, c)}
    if layout is None and all(fits.values()):
        raise ValueError(
            f"frames of shape {tuple(frames.shape)} read both as (T, C, H, W) and as "
            f"channels-last (T, H, W, C) for an input of {input_shape}: pass layout='NCHW' or "
            "layout='NHWC'"
        )
    read_as = layout or ("NHWC" if fits["NHWC"] else "NCHW")
    if not fits[read_as]:
        expected = f"(T, {c}, {h}, {w})" if layout != "NHWC" else f"(T, {h}, {w}, {c})"
        if layout is None:
            expected += f" or channels-last (T, {h}, {w}, {c})"
        raise ValueError(
            f"frames of shape {tuple(frames.shape)} do not fit this network: expected {expected}"
        )
    if read_as == "NHWC":
        frames = frames.permute(0, 3, 1, 2)
    if not (frames.dtype == torch.uint8 or frames.is_floating_point()):
        raise ValueError(f"frames must be uint8 pixels or floats, got {frames.dtype}")
    return frames


class FrameSource:
    """Re-iterable chunks of (T, C, H, W) frames, accepting the forms ``HSFA.fit`` takes.

    ``frames`` is an array or tensor of shape (T, C, H, W) or channels-last (T, H, W, C) (a
    view; nothing is copied whole), or a re-iterable of such chunks, each optionally a
    ``(frames, episode_starts[, sample_weights])`` tuple. Chunks continue each other unless a
    chunk's ``episode_starts`` marks its first frame. ``layout`` as in :func:`video_frames`.
    """

    def __init__(
        self,
        frames: Any,
        input_shape: tuple[int, int, int],
        episode_starts: Any = None,
        sample_weights: Any = None,
        batch_size: int = 256,
        device: torch.device | str = "cpu",
        layout: str | None = None,
    ) -> None:
        self.input_shape = tuple(input_shape)
        self.layout = layout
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
        frames = video_frames(frames, self.input_shape, self.layout)
        t = frames.shape[0]
        if starts is not None:
            starts = episode_start_mask(starts, t)
        if weights is not None:
            weights = sample_weight_vector(weights, t)
        return frames, starts, weights

    def __iter__(self) -> Iterator[Chunk]:
        offset, pixels = 0, None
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
            if pixels is not None and pixels != (frames.dtype == torch.uint8):
                raise ValueError(
                    f"the chunk at frame {offset} is {frames.dtype} but an earlier one was "
                    f"{'uint8' if pixels else 'float'}: uint8 pixels are divided by 255 and "
                    "floats are taken as they are, so the chunks would be on two scales; give "
                    "every chunk the same dtype"
                )
            pixels = frames.dtype == torch.uint8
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
