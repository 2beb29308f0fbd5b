"""Streamed sufficient statistics of a signal and of its one-step differences.

Slow feature analysis needs three sums: of ``x``, of ``x x^T`` and of ``d d^T`` for the
one-step differences ``d = x(t+1) - x(t)``. They are accumulated here in float64 from float32
batches, so a fit can stream any number of chunks (and could add up chunks from several
devices). Differences are never taken across an episode start.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .checks import (
    check_count,
    check_finite,
    check_non_negative,
    episode_start_mask,
    sample_weight_vector,
)

__all__ = ["SlownessStatistics", "symmetric_gram"]


def symmetric_gram(x: Tensor, block: int = 192) -> Tensor:
    """``x.T @ x`` for ``x`` of shape (M, D), computing only the upper block triangle.

    A Gram matrix is symmetric, so for wide ``x`` it is cheaper to compute the blocks on and
    above the diagonal and mirror them (about ``(1 + 1/b) / 2`` of the work for ``b`` blocks).
    """
    d = x.shape[1]
    if d <= block * 3 // 2:
        return x.T @ x
    out = x.new_empty(d, d)
    edges = list(range(0, d, block)) + [d]
    for a0, a1 in zip(edges[:-1], edges[1:], strict=True):
        left = x[:, a0:a1]
        # one product for the diagonal block and everything to its right
        right = left.T @ x[:, a0:]
        out[a0:a1, a0:] = right
        out[a1:, a0:a1] = right[:, a1 - a0 :].T
    return out


class SlownessStatistics:
    """Accumulates mean, covariance and difference second moments of a (T, ..., D) signal.

    Every middle axis (for example patch positions of a receptive field) is pooled: the
    statistics treat each position as another sample, and a difference is taken between the
    same position in consecutive frames. Consecutive :meth:`update` calls continue one time
    series unless the new chunk starts an episode.

    Args:
        dim: D, the feature dimension.
    """

    def __init__(self, dim: int) -> None:
        self.dim = check_count(dim, "dim")
        self.peak = 0.0  # the largest absolute shifted value, for messages
        self.count = 0  # samples (frames x positions)
        self.n_frames = 0
        self.n_positions: int | None = None
        self.diff_count = 0  # differences (frame pairs x positions)
        self._shift: Tensor | None = None  # first chunk's mean, for numerically stable sums
        self._sum: Tensor | None = None
        self._gram: Tensor | None = None
        self._diff_gram: Tensor | None = None
        self._diff_weight = 0.0
        self._time_sum: Tensor | None = None  # sum of t * x, to orient features in time
        self._last: Tensor | None = None
        self._last_weight: Tensor | None = None
        self.noise_variance = 0.0

    def update(
        self,
        x: Tensor,
        episode_starts: Tensor | None = None,
        sample_weights: Tensor | None = None,
    ) -> None:
        """Add a chunk.

        Args:
            x: (T, ..., D) float tensor, time-ordered; float64 is shifted by the first
                chunk's mean before it is rounded to float32 for the products.
            episode_starts: (T,) bool, True where a frame begins a new episode; no difference
                ends at such a frame. None: the chunk continues the previous one.
            sample_weights: (T,) non-negative weights; a difference is weighted by the
                geometric mean of the weights of its two frames (learning-rate adaptation).
        """
        if not isinstance(x, Tensor) or not x.is_floating_point():
            what = type(x).__name__ if not isinstance(x, Tensor) else f"a {x.dtype} tensor"
            raise TypeError(f"update() takes a float tensor, got {what}; convert it with .float()")
        if x.ndim < 2 or x.shape[-1] != self.dim:
            raise ValueError(f"expected a (T, ..., {self.dim}) chunk, got shape {tuple(x.shape)}")
        t = x.shape[0]
        if t == 0:
            return
        x = x.detach().reshape(t, -1, self.dim)  # statistics: no gradient flows through them
        if self.n_positions is None:
            self.n_positions = x.shape[1]
        elif x.shape[1] != self.n_positions:
            raise ValueError(
                f"chunk has {x.shape[1]} positions per frame, earlier chunks had {self.n_positions}"
            )
        device = x.device
        if self._shift is None:
            self._shift = x.reshape(-1, self.dim).mean(0, dtype=torch.float64)
            zeros = torch.zeros(self.dim, self.dim, dtype=torch.float64, device=device)
            self._sum = torch.zeros(self.dim, dtype=torch.float64, device=device)
            self._gram, self._diff_gram = zeros, zeros.clone()
            self._time_sum = torch.zeros(self.dim, dtype=torch.float64, device=device)
        if x.dtype == torch.float64:  # shift before rounding, so an offset costs no precision
            xs = (x - self._shift).float()
        else:
            xs = x.float() - self._shift.float()
        peak = float(xs.abs().amax())  # one pass: NaN and inf propagate into it
        if not math.isfinite(peak):
            check_finite(x, "signal", self.n_frames)  # as given: a NaN shift would hide the index
            raise ValueError(
                f"the signal's values (up to {float(x.abs().amax()):.3g}) overflow float32 once "
                "centred; rescale the signal, e.g. divide it by its standard deviation"
            )
        self.peak = max(self.peak, peak)
        frame_sums = xs.sum(1).double()  # (T, D)
        self._sum += frame_sums.sum(0)
        times = torch.arange(self.n_frames, self.n_frames + t, device=device, dtype=torch.float64)
        self._time_sum += times @ frame_sums

        starts = None if episode_starts is None else episode_start_mask(episode_starts, t, device)
        weights = (
            None if sample_weights is None else sample_weight_vector(sample_weights, t, device)
        )
        if weights is None and t > 1:
            self._add_paired(xs, starts)
        else:
            self._gram += symmetric_gram(xs.reshape(-1, self.dim)).double()
            if t > 1:
                self._add_differences(
                    xs[1:] - xs[:-1],
                    None if starts is None else ~starts[1:],
                    None if weights is None else torch.sqrt(weights[1:] * weights[:-1]),
                )
        # the difference from the previous chunk's last frame
        if self._last is not None and (starts is None or not starts[0]):
            last_w = 1.0 if self._last_weight is None else self._last_weight
            w = None if weights is None else torch.sqrt(last_w * weights[:1])
            self._add_differences(xs[:1] - self._last[None], None, w)
        self._last = xs[-1].clone()
        if weights is not None:
            self._last_weight = weights[-1:]
        self.count += t * self.n_positions
        self.n_frames += t

    def _add_paired(self, xs: Tensor, starts: Tensor | None) -> None:
        """Gram of the samples and of their differences with a quarter fewer products.

        For consecutive frames a, b: ``a a^T + b b^T = ((a + b)(a + b)^T + (b - a)(b - a)^T) / 2``
        and ``b - a`` is itself a one-step difference. Pairing frames (0, 1), (2, 3), ... gives
        the samples' Gram and the even differences' Gram from 2 products of T/2 rows; the odd
        differences need a third. That is 1.5 T rows of products instead of 2 T.
        """
        t, dim = xs.shape[0], self.dim
        m = t // 2
        first, second = xs[0 : 2 * m : 2], xs[1 : 2 * m : 2]
        steps = second - first  # the differences ending at frames 1, 3, 5, ...
        invalid = None if starts is None else starts[1 : 2 * m : 2]
        if invalid is not None and invalid.any():
            across = symmetric_gram(steps[invalid].reshape(-1, dim))
            steps[invalid] = 0
        else:
            across, invalid = None, None
        step_gram = symmetric_gram(steps.reshape(-1, dim))
        gram = symmetric_gram((first + second).reshape(-1, dim)) + step_gram
        if across is not None:
            gram += across
        self._gram += gram.double() / 2
        if t % 2:
            self._gram += symmetric_gram(xs[-1]).double()
        n_steps = m if invalid is None else m - int(invalid.sum())
        self._diff_gram += step_gram.double()
        self._diff_weight += float(n_steps * self.n_positions)
        self.diff_count += n_steps * self.n_positions
        n_odd = (t - 1) // 2  # the differences ending at frames 2, 4, ...
        if n_odd:
            self._add_differences(
                xs[2 : 2 * n_odd + 1 : 2] - xs[1 : 2 * n_odd : 2],
                None if starts is None else ~starts[2 : 2 * n_odd + 1 : 2],
                None,
            )

    def _add_differences(self, diffs: Tensor, valid: Tensor | None, w: Tensor | None) -> None:
        """Accumulate (m, L, D) differences; ``valid`` (m,) masks those across episode starts."""
        if valid is not None and not valid.all():
            diffs, w = diffs[valid], None if w is None else w[valid]
        m = diffs.shape[0]
        if m == 0:
            return
        if w is not None:
            diffs = diffs * w.sqrt().to(diffs.dtype)[:, None, None]
            self._diff_weight += float(w.sum()) * self.n_positions
        else:
            self._diff_weight += float(m * self.n_positions)
        self._diff_gram += symmetric_gram(diffs.reshape(-1, self.dim)).double()
        self.diff_count += m * self.n_positions

    def add_noise(self, std: float) -> None:
        """Add, in expectation, white Gaussian noise of ``std`` to every sample.

        Noise of variance s^2 independent across samples raises the covariance by s^2 I and
        the difference second moment by 2 s^2 I; adding that directly gives the statistics the
        noise would give on average, without drawing it.
        """
        self.noise_variance += check_non_negative(std, "noise std") ** 2

    def _check(self) -> None:
        if self.count == 0:
            raise ValueError("no data was accumulated")

    @property
    def mean(self) -> Tensor:
        """(D,) float64 sample mean."""
        self._check()
        return self._shift + self._sum / self.count

    @property
    def covariance(self) -> Tensor:
        """(D, D) float64 covariance (normalised by the number of samples)."""
        self._check()
        m = self._sum / self.count
        cov = self._gram / self.count - torch.outer(m, m)
        return cov + self.noise_variance * torch.eye(self.dim, dtype=cov.dtype, device=cov.device)

    @property
    def difference_covariance(self) -> Tensor:
        """(D, D) float64 (weighted) mean of ``d d^T`` over the one-step differences."""
        if self.diff_count == 0:
            raise ValueError(
                "no one-step differences: every frame starts an episode or the signal has a "
                "single frame; slow feature analysis needs consecutive frames of one episode"
            )
        if self._diff_weight <= 0:
            raise ValueError(
                f"all {self.diff_count} one-step differences have weight 0 (each weighs the "
                "geometric mean of its two frames' sample_weights): give consecutive frames "
                "positive weights"
            )
        diff_cov = self._diff_gram / self._diff_weight
        eye = torch.eye(self.dim, dtype=diff_cov.dtype, device=diff_cov.device)
        return diff_cov + 2 * self.noise_variance * eye

    @property
    def time_covariance(self) -> Tensor:
        """(D,) float64 covariance of x with the frame index, used to orient features."""
        self._check()
        t_mean = (self.n_frames - 1) / 2
        return (self._time_sum - t_mean * self._sum) / self.count
