"""Checks of arguments and inputs, raising errors that name the problem and the fix."""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "check_count",
    "check_finite",
    "check_non_negative",
    "check_rank_tol",
    "episode_start_mask",
    "real_tensor",
    "sample_weight_vector",
]


def check_count(value: Any, name: str, minimum: int = 1) -> int:
    """``value`` as an int >= ``minimum``; bools, floats and strings are refused."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise TypeError(f"{name} must be a whole number, got {value!r} ({type(value).__name__})")
    if value < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {value}")
    return int(value)


def check_non_negative(value: Any, name: str, positive: bool = False) -> float:
    """``value`` as a finite float >= 0 (> 0 with ``positive``)."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if value < 0 or (positive and value == 0):
        raise ValueError(f"{name} must be {'positive' if positive else '>= 0'}, got {value}")
    return float(value)


def check_rank_tol(rank_tol: float | None) -> float | None:
    """``rank_tol`` is None (the default) or a relative variance in [0, 1)."""
    if rank_tol is None:
        return None
    tol = check_non_negative(rank_tol, "rank_tol")
    if tol >= 1:
        raise ValueError(
            f"rank_tol is a variance relative to the largest and must be below 1, got {tol:g}; "
            "leave it at None for the statistics' precision"
        )
    return tol


def real_tensor(x: Any, what: str) -> Tensor:
    """A tensor of real numbers from a tensor, an array or a list (numpy arrays share memory)."""
    if isinstance(x, Tensor):
        t = x
    else:
        try:
            a = np.asarray(x) if isinstance(x, (list, tuple)) or hasattr(x, "__array__") else None
        except ValueError:  # ragged lists
            a = None
        if a is None or a.dtype.kind not in "biuf":
            kind = type(x).__name__ if a is None else f"array of dtype {a.dtype}"
            raise TypeError(f"{what} must be a tensor or an array of real numbers, got {kind}")
        if not a.flags.writeable:  # e.g. a memory-mapped npz member; torch warns otherwise
            a = a.copy()
        t = torch.from_numpy(a)
    if t.is_complex():
        raise TypeError(f"{what} is complex; pass its real part (x.real) or magnitude (x.abs())")
    return t


def check_finite(
    x: Tensor, what: str, offset: int = 0, unit: str = "index", fix: str = "clean the data"
) -> None:
    """Raise naming the first sample (along axis 0, counted from ``offset``) with a NaN or inf."""
    if x.is_floating_point() and x.numel() and not torch.isfinite(x).all():
        bad = (~torch.isfinite(x)).reshape(x.shape[0], -1).any(1).nonzero()[0, 0].item()
        raise ValueError(f"{what} contain NaN or inf (first at {unit} {offset + bad}); {fix}")


def episode_start_mask(starts: Any, length: int, device: torch.device | None = None) -> Tensor:
    """``episode_starts`` as a (length,) bool tensor: bools, or numbers that are all 0 or 1."""
    s = real_tensor(starts, "episode_starts")
    if s.shape != (length,):
        raise ValueError(
            f"episode_starts must have shape ({length},), one flag per frame; got {tuple(s.shape)}"
        )
    if s.dtype != torch.bool:
        if not ((s == 0) | (s == 1)).all():
            raise ValueError(
                "episode_starts must be bool (True at each episode's first frame) or 0/1, got "
                f"other values such as {s[(s != 0) & (s != 1)][0].item()!r}"
            )
        s = s != 0
    return s.to(device) if device is not None else s


def sample_weight_vector(weights: Any, length: int, device: torch.device | None = None) -> Tensor:
    """``sample_weights`` as a (length,) float64 tensor of finite, non-negative weights."""
    w = real_tensor(weights, "sample_weights")
    if w.shape != (length,):
        raise ValueError(
            f"sample_weights must have shape ({length},), one weight per frame; got "
            f"{tuple(w.shape)}"
        )
    w = w.to(device=device, dtype=torch.float64)
    if not torch.isfinite(w).all() or (w < 0).any():
        raise ValueError("sample_weights must be finite and non-negative")
    if length and w.max() > MAX_WEIGHT:
        # products of two weights must stay finite; only their ratios matter
        raise ValueError(
            f"sample_weights go up to {float(w.max()):.3g}; only their ratios matter, so divide "
            f"them by their maximum (at most {MAX_WEIGHT:.0e} is accepted)"
        )
    return w


#: the largest sample weight: weighted differences are squared in float32 (max 3.4e38)
MAX_WEIGHT = 1e12
