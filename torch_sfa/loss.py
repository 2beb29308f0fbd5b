"""A differentiable SFA objective, for fine-tuning fitted layers (or any network) by gradient."""

from __future__ import annotations

import torch
from torch import Tensor

from .checks import check_non_negative, episode_start_mask

__all__ = ["slowness_loss"]


def slowness_loss(
    y: Tensor, episode_starts: Tensor | None = None, decorrelation: float = 1.0
) -> Tensor:
    """Mean delta value of the outputs plus a penalty on their correlations.

    ``loss = mean_j <(dy_j/dt)^2> / Var(y_j) + decorrelation * ||Corr(y) - I||_F^2 / F``.
    The first term is SFA's objective made scale-free (it replaces the unit-variance
    constraint); the second replaces the decorrelation constraint. Unlike closed-form SFA it
    does not order the features by slowness.

    Args:
        y: (T, F) time-ordered outputs of a batch.
        episode_starts: (T,) bool; no difference is taken into a frame that starts an episode.
        decorrelation: weight of the correlation penalty.

    Returns:
        A scalar tensor.

    Raises:
        ValueError: for outputs that are not (T, F) floats, or hold NaN or inf (checked on the
            loss, one device sync; not while compiling).
    """
    check_non_negative(decorrelation, "decorrelation")
    if not isinstance(y, Tensor) or not y.is_floating_point():
        what = f"a {y.dtype} tensor" if isinstance(y, Tensor) else type(y).__name__
        raise TypeError(f"slowness_loss takes the float outputs of a network, got {what}")
    if y.ndim != 2 or y.shape[0] < 2 or y.shape[1] < 1:
        raise ValueError(
            f"expected (T, F) outputs with T >= 2 and F >= 1, got shape {tuple(y.shape)}"
        )
    yc = y - y.mean(0)
    var = yc.pow(2).mean(0).clamp_min(torch.finfo(y.dtype).tiny)
    d = yc[1:] - yc[:-1]
    if episode_starts is not None:
        d = d[~episode_start_mask(episode_starts, y.shape[0], y.device)[1:]]
    if d.shape[0] == 0:
        raise ValueError(
            "no one-step differences: every frame after the first starts an episode; the "
            "slowness loss needs consecutive frames of one episode"
        )
    z = yc / var.sqrt()  # standardised; a constant output stays 0 (sqrt(var_i var_j) underflows)
    corr = z.T @ z / y.shape[0]
    eye = torch.eye(y.shape[1], dtype=y.dtype, device=y.device)
    loss = (d.pow(2).mean(0) / var).mean() + decorrelation * (corr - eye).pow(2).sum() / y.shape[1]
    if not torch.compiler.is_compiling() and not torch.isfinite(loss):
        raise ValueError(
            "the slowness loss is not finite: the outputs contain NaN or inf (or overflow); "
            "check the network's input and its learning rate"
        )
    return loss
