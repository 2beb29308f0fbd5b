"""Linear slow feature analysis, fitted in closed form."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .checks import check_count, check_rank_tol, real_tensor
from .statistics import SlownessStatistics

__all__ = [
    "FittedModule",
    "NotFittedError",
    "SlowFeatureAnalysis",
    "default_rank_tol",
    "solve_sfa",
]


class NotFittedError(RuntimeError):
    """Raised when a module is used before it was fitted."""


def default_rank_tol(dim: int) -> float:
    """The rank threshold: ten times float32's machine epsilon (1.2e-6), whatever ``dim``.

    The statistics sum float32 products in float64, so an eigenvalue of the covariance is
    only known to within a few float32 epsilons of the largest: rounding-only directions (an
    input of rank 2 spread over 50 channels) came out at 4e-8 of the largest eigenvalue, and
    the eigenvalues of the paper's 300-dimensional pixel patches differed from exact float64
    ones by 3e-9 of the largest, while their smallest real variances are above 1e-6 of it.
    Directions below the threshold are rounding, not signal. (``dim`` is accepted for
    thresholds that grow with the dimension.)
    """
    return 10 * torch.finfo(torch.float32).eps


#: the smallest variance that float32 products represent to a few digits (normal float32s
#: end at 1.2e-38; squares of values below about 1e-19 lose their precision)
FLOAT32_RESOLVED = 1e-30


def solve_sfa(
    stats: SlownessStatistics,
    n_components: int,
    rank_tol: float | None = None,
    name: str = "SFA",
) -> tuple[Tensor, Tensor, int]:
    """Solve ``C_dot w = lambda C w`` for the ``n_components`` smallest ``lambda``.

    Whitens with the eigendecomposition of the covariance ``C``, dropping the directions in
    which the data's variance is below ``rank_tol`` (default :func:`default_rank_tol`) times
    the largest, unless the statistics' added noise (``stats.noise_variance``, known exactly)
    is above that floor; then diagonalises the whitened difference covariance. Features are
    oriented so that each correlates positively with time.

    Returns:
        projection: (D, n_components) float64, ``y = (x - mean) @ projection``.
        delta: (n_components,) float64 delta values (mean squared one-step difference of each
            unit-variance output), ascending and never negative.
        rank: the number of input directions kept (D minus the dropped ones).
    """
    if stats.count <= stats.dim:
        raise ValueError(
            f"{name}: too few samples for {stats.dim}-dimensional input: got {stats.count} "
            f"({stats.n_frames} frames x {stats.n_positions} positions); fitting needs more "
            f"than {stats.dim}. Fit on more frames."
        )
    tol = default_rank_tol(stats.dim) if rank_tol is None else rank_tol
    cov, diff_cov = stats.covariance, stats.difference_covariance
    if not (torch.isfinite(cov).all() and torch.isfinite(diff_cov).all()):
        raise ValueError(
            f"{name}: the signal's second moments overflow float32 products (values up to "
            f"about {stats.peak:.1e}); rescale the signal, e.g. divide it by its standard "
            "deviation"
        )
    evals, evecs = torch.linalg.eigh(cov)
    # the noise is added to every direction exactly; rounding is in the data's part only
    data_evals = evals - stats.noise_variance
    largest = float(data_evals[-1])
    if 0 < largest < FLOAT32_RESOLVED and stats.noise_variance < FLOAT32_RESOLVED:
        raise ValueError(
            f"{name}: the signal's variance ({largest:.1e}) is below what float32 products "
            f"resolve ({FLOAT32_RESOLVED:.0e}); rescale the signal, e.g. divide it by its "
            "standard deviation"
        )
    floor = tol * max(largest, torch.finfo(evals.dtype).tiny)
    keep = (data_evals > floor) | (stats.noise_variance > floor)
    rank = int(keep.sum())
    if rank < n_components:
        raise ValueError(
            f"{name}: the input spans only {rank} of its {stats.dim} directions above the "
            f"statistics' precision (variance > {float(tol):.1e} x the largest) but "
            f"{n_components} slow features were asked for; ask for at most {rank}, fit on "
            "more varied data, or add noise"
        )
    whitening = evecs[:, keep] / evals[keep].sqrt()
    delta, rotation = torch.linalg.eigh(whitening.T @ diff_cov @ whitening)
    projection = whitening @ rotation[:, :n_components]
    sign = torch.sign(stats.time_covariance @ projection)
    sign[sign == 0] = 1
    return projection * sign, delta[:n_components].clamp_min(0), rank


def as_signal_chunks(
    x: Any, episode_starts: Any = None, sample_weights: Any = None
) -> Iterable[tuple[Tensor, Tensor | None, Tensor | None]]:
    """Normalise the accepted inputs of :meth:`SlowFeatureAnalysis.fit` to (x, starts, w) chunks.

    Starts and weights are passed on as given; :meth:`SlownessStatistics.update` checks them.
    """
    if isinstance(x, Tensor) or hasattr(x, "__array__"):
        yield real_tensor(x, "the signal"), episode_starts, sample_weights
        return
    if episode_starts is not None or sample_weights is not None:
        raise ValueError(
            "with an iterable of chunks, pass episode starts and weights inside the chunks "
            "as (x, episode_starts[, sample_weights]) tuples"
        )
    if not hasattr(x, "__iter__") or isinstance(x, (str, bytes, dict)):
        raise TypeError(
            f"expected a (T, D) tensor or array, or an iterable of them, got {type(x).__name__}"
        )
    for chunk in x:
        if isinstance(chunk, tuple) and 1 <= len(chunk) <= 3:
            parts = (*chunk, None, None)[:3]
        elif isinstance(chunk, Tensor) or hasattr(chunk, "__array__"):
            parts = (chunk, None, None)
        else:
            raise TypeError(
                "each chunk must be a (T, D) tensor or array, or an (x, episode_starts"
                f"[, sample_weights]) tuple; got {type(chunk).__name__}"
                + (f" of length {len(chunk)}" if isinstance(chunk, tuple) else "")
                + ("; for a nested list pass np.asarray(x)" if isinstance(chunk, list) else "")
            )
        yield real_tensor(parts[0], "the signal"), parts[1], parts[2]


class FittedModule(nn.Module):
    """A module with closed-form fitted state: ``is_fitted`` is a Python bool (no device read).

    The ``fitted`` buffer carries the flag through ``state_dict``; loading one sets the bool.
    """

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("fitted", torch.tensor(False))
        self._fitted = False

    @property
    def is_fitted(self) -> bool:
        return self._fitted

    def _mark_fitted(self) -> None:
        self.fitted.fill_(True)
        self._fitted = True

    def __setstate__(self, state: dict) -> None:  # modules pickled before the bool existed
        super().__setstate__(state)
        if "_fitted" not in self.__dict__:
            self._fitted = bool(self._buffers["fitted"])

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        flag = state_dict.get(prefix + "fitted")
        if isinstance(flag, Tensor) and flag.numel() == 1:
            self._fitted = bool(flag)  # read once, when loading


class SlowFeatureAnalysis(FittedModule):
    """Linear SFA: ``y = (x - mean) @ W``, the slowest decorrelated unit-variance projections.

    Fitted state: ``weight`` (n_components, in_features) and ``bias`` (n_components,) as
    parameters, created with ``requires_grad=False`` since they are fitted in closed form;
    ``requires_grad_(True)`` makes them fine-tunable by gradient. ``mean`` and ``delta`` (the
    delta values, ascending) are buffers.

    Args:
        in_features: D, the input dimension.
        n_components: number of slow features to keep.
        rank_tol: relative variance below which input directions count as degenerate
            (default :func:`default_rank_tol`: 10 x float32's epsilon). After a fit,
            ``input_rank`` says how many directions were kept.

    Shape:
        input (N, *, D) -> output (N, *, n_components).
    """

    def __init__(self, in_features: int, n_components: int, rank_tol: float | None = None) -> None:
        super().__init__()
        in_features = check_count(in_features, "in_features")
        n_components = check_count(n_components, "n_components")
        if n_components > in_features:
            raise ValueError(
                f"n_components={n_components} exceeds in_features={in_features}: SFA cannot "
                "extract more features than its input has dimensions"
            )
        self.in_features, self.n_components = in_features, n_components
        self.rank_tol = check_rank_tol(rank_tol)
        self.weight = nn.Parameter(torch.zeros(n_components, in_features), requires_grad=False)
        self.bias = nn.Parameter(torch.zeros(n_components), requires_grad=False)
        self.register_buffer("mean", torch.zeros(in_features))
        self.register_buffer("delta", torch.zeros(n_components))
        self.input_rank: int | None = None  # directions kept by the last fit

    @torch.no_grad()
    def fit_statistics(self, stats: SlownessStatistics, name: str = "SFA") -> SlowFeatureAnalysis:
        """Set the fitted state from accumulated statistics."""
        if stats.dim != self.in_features:
            raise ValueError(f"{name}: statistics of dim {stats.dim}, expected {self.in_features}")
        projection, delta, self.input_rank = solve_sfa(
            stats, self.n_components, self.rank_tol, name
        )
        mean = stats.mean
        self.weight.copy_(projection.T)
        self.bias.copy_(-(mean @ projection))
        self.mean.copy_(mean)
        self.delta.copy_(delta)
        self._mark_fitted()
        return self

    @torch.no_grad()
    def rotate_(self, rotation: Tensor) -> SlowFeatureAnalysis:
        """Make the outputs ``y @ rotation`` (an orthogonal (F, F) matrix keeps them
        decorrelated with unit variance; other matrices are not refused, but the delta
        values then mean little). The delta values become those of the rotated features,
        ``diag(R^T diag(delta) R)``, and are no longer sorted."""
        f = self.n_components
        if rotation.shape != (f, f):
            raise ValueError(f"expected a ({f}, {f}) rotation, got {tuple(rotation.shape)}")
        r = rotation.to(self.weight)
        self.weight.copy_(r.T @ self.weight)
        self.bias.copy_(self.bias @ r)
        self.delta.copy_((rotation.double().pow(2).T @ self.delta.double()).to(self.delta))
        return self

    def fit(
        self,
        x: Any,
        episode_starts: Any = None,
        sample_weights: Any = None,
    ) -> SlowFeatureAnalysis:
        """Fit on a time-ordered signal.

        Args:
            x: (T, D) array or tensor, or an iterable of such chunks (or of
                ``(x, episode_starts[, sample_weights])`` tuples) that continue each other.
            episode_starts: (T,) bool, True at the first sample of each episode; no
                difference is taken across it.
            sample_weights: (T,) non-negative weights of the samples; each difference is
                weighted by the geometric mean of its two samples' weights.
        """
        stats = SlownessStatistics(self.in_features)
        device = self.mean.device
        for chunk, starts, weights in as_signal_chunks(x, episode_starts, sample_weights):
            if chunk.ndim != 2 or chunk.shape[1] != self.in_features:
                raise ValueError(
                    f"expected a (T, {self.in_features}) signal, got shape {tuple(chunk.shape)}"
                )
            # float64 stays float64: the statistics shift it before rounding to float32
            dtype = torch.float64 if chunk.dtype == torch.float64 else torch.float32
            stats.update(chunk.to(device=device, dtype=dtype), starts, weights)
        return self.fit_statistics(stats)

    def forward(self, x: Tensor) -> Tensor:
        if not self.is_fitted:
            raise NotFittedError(f"{type(self).__name__} is not fitted: call fit() first")
        x = feature_input(x, self.in_features, type(self).__name__, self.weight.dtype)
        if x.dtype == torch.float64:  # centre first: a large offset would swamp float32
            return F.linear(x - self.mean.double(), self.weight.double())
        return F.linear(x, self.weight, self.bias)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, n_components={self.n_components}"


def feature_input(x: Tensor, in_features: int, owner: str, dtype: torch.dtype) -> Tensor:
    """A (N, *, in_features) tensor for a forward pass: float64 as it is (it is centred in
    float64), anything else in the module's ``dtype``."""
    if not isinstance(x, Tensor):
        raise TypeError(
            f"{owner} expects a torch.Tensor, got {type(x).__name__}; pass torch.as_tensor(x)"
        )
    if x.ndim == 0 or x.shape[-1] != in_features:
        raise ValueError(f"{owner} expects (N, *, {in_features}) input, got shape {tuple(x.shape)}")
    if x.is_complex():
        raise TypeError(f"{owner} expects real input, got {x.dtype}")
    if x.dtype in (torch.float64, dtype):
        return x
    return x.to(dtype)
