"""Measures of slowness."""

from __future__ import annotations

import torch
from torch import Tensor

from .checks import check_finite, episode_start_mask, real_tensor

__all__ = ["delta_values"]


def delta_values(y: Tensor, episode_starts: Tensor | None = None, normalize: bool = True) -> Tensor:
    """Delta value of each feature: the mean squared one-step difference.

    Args:
        y: (T, F) time-ordered features.
        episode_starts: (T,) bool; differences ending at an episode start are left out.
        normalize: divide by each feature's variance, so that features of any scale compare
            (on an SFA's training data the outputs have unit variance and this changes nothing).

    Returns:
        (F,) float64 delta values; smaller is slower.

    Raises:
        ValueError: when no difference is left (every frame starts an episode), or, with
            ``normalize``, when a feature is constant (its variance is zero).
    """
    y = real_tensor(y, "features").double()
    if y.ndim != 2 or y.shape[0] < 2 or y.shape[1] < 1:
        raise ValueError(
            f"expected (T, F) features with T >= 2 and F >= 1, got shape {tuple(y.shape)}"
        )
    check_finite(y, "features")
    d = y[1:] - y[:-1]
    if episode_starts is not None:
        d = d[~episode_start_mask(episode_starts, y.shape[0], y.device)[1:]]
    if d.shape[0] == 0:
        raise ValueError(
            "no one-step differences: every frame after the first starts an episode; delta "
            "values need consecutive frames of one episode"
        )
    delta = d.pow(2).mean(0)
    if normalize:
        var = y.var(0, unbiased=False)
        constant = (var <= torch.finfo(y.dtype).tiny).nonzero().flatten().tolist()
        if constant:
            raise ValueError(
                f"features {constant} are constant over these frames: their normalised delta "
                "value is undefined (pass normalize=False for the raw mean squared difference)"
            )
        delta = delta / var
    return delta
