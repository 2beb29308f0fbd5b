"""Principal component analysis in closed form, the baseline beside SFA."""

from __future__ import annotations

import warnings
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from .checks import check_count, check_finite
from .sfa import (
    FLOAT32_RESOLVED,
    FittedModule,
    NotFittedError,
    as_signal_chunks,
    default_rank_tol,
    feature_input,
)
from .statistics import symmetric_gram

__all__ = ["PrincipalComponents"]


class PrincipalComponents(FittedModule):
    """The leading principal components of (N, D) data, whitened by default.

    Fitted from streamed float64-accumulated moments with ``torch.linalg.eigh``. For wide
    inputs (D > ``exact_max_dim``) the D x D covariance is never formed: a randomized subspace
    iteration (several passes over the data, which must then be an array or a re-iterable)
    finds the leading eigenvectors.

    Buffers: ``mean`` (D,), ``components`` (n_components, D), ``explained_variance``
    (n_components,), ``total_variance`` ().

    Shape:
        input (N, D) -> output (N, n_components).
    """

    def __init__(
        self,
        in_features: int,
        n_components: int = 32,
        whiten: bool = True,
        exact_max_dim: int = 4096,
        n_iter: int = 6,
        seed: int = 0,
    ) -> None:
        super().__init__()
        in_features = check_count(in_features, "in_features")
        n_components = check_count(n_components, "n_components")
        if n_components > in_features:
            raise ValueError(f"n_components={n_components} exceeds in_features={in_features}")
        if not isinstance(whiten, bool):
            raise TypeError(f"whiten must be True or False, got {whiten!r}")
        exact_max_dim = check_count(exact_max_dim, "exact_max_dim", minimum=0)
        n_iter = check_count(n_iter, "n_iter", minimum=0)
        self.in_features, self.n_components, self.whiten = in_features, n_components, whiten
        self.exact_max_dim, self.n_iter, self.seed = exact_max_dim, n_iter, seed
        self.register_buffer("mean", torch.zeros(in_features))
        self.register_buffer("components", torch.zeros(n_components, in_features))
        self.register_buffer("explained_variance", torch.zeros(n_components))
        self.register_buffer("total_variance", torch.zeros((), dtype=torch.float64))

    @property
    def explained_variance_ratio(self) -> Tensor:
        """(n_components,) fraction of the total variance each component explains."""
        if not self.is_fitted:
            raise NotFittedError("PrincipalComponents is not fitted: call fit() first")
        return self.explained_variance / self.total_variance.float()

    def _chunks(self, x: Any):
        """(n, D) float32 or float64 parts of the data (float64 stays float64 until centred)."""
        device = self.mean.device
        for chunk, _, _ in as_signal_chunks(x):
            if chunk.ndim != 2 or chunk.shape[1] != self.in_features:
                raise ValueError(
                    f"expected (N, {self.in_features}) data, got shape {tuple(chunk.shape)}"
                )
            dtype = torch.float64 if chunk.dtype == torch.float64 else torch.float32
            for i in range(0, chunk.shape[0], 1024):
                part = chunk[i : i + 1024].to(device=device, dtype=dtype)
                check_finite(part, "the data", i, "row", "clean the data before fitting")
                yield part

    @torch.no_grad()
    def fit(self, x: Any) -> PrincipalComponents:
        """Fit on (N, D) data: an array, a tensor or a re-iterable of (n, D) chunks."""
        d, k = self.in_features, self.n_components
        dev = self.mean.device
        if not (isinstance(x, Tensor) or hasattr(x, "__array__")) and iter(x) is x:
            raise TypeError(
                "x is a one-shot iterator (e.g. a generator), but fitting reads the data "
                "several times; pass a list of chunks or an object whose __iter__ starts over"
            )
        count, total = 0, torch.zeros(d, dtype=torch.float64, device=dev)
        sq = torch.zeros((), dtype=torch.float64, device=dev)
        for part in self._chunks(x):
            count += part.shape[0]
            total += part.sum(0, dtype=torch.float64)
        if count <= k:
            raise ValueError(f"PCA of {k} components needs more than {k} samples, got {count}")
        mean = total / count

        def centred(part: Tensor) -> Tensor:  # float64 is centred before it is rounded
            return (part - mean.to(part.dtype)).float()

        if d <= self.exact_max_dim:
            gram = torch.zeros(d, d, dtype=torch.float64, device=dev)
            for part in self._chunks(x):
                gram += symmetric_gram(centred(part)).double()
            cov = _finite(gram / count)
            evals, evecs = torch.linalg.eigh(cov)
            evals, evecs = evals.flip(0)[:k], evecs.flip(1)[:, :k]
            sq = cov.trace()
        else:
            # randomized subspace iteration on C = X_c^T X_c / n, one pass per product
            g = torch.Generator(dev).manual_seed(self.seed)
            q = torch.randn(d, k + 16, generator=g, device=dev, dtype=torch.float64)
            q = torch.linalg.qr(q).Q
            for it in range(self.n_iter + 1):
                z = torch.zeros_like(q)
                q32 = q.float()
                for part in self._chunks(x):
                    xc = centred(part)
                    z += (xc.T @ (xc @ q32)).double()
                    if it == 0:
                        sq += xc.double().pow(2).sum()
                z = _finite(z / count)
                if it < self.n_iter:
                    q = torch.linalg.qr(z).Q
            # Rayleigh-Ritz on the final subspace: q^T C q from z = C q
            evals, rot = torch.linalg.eigh(q.T @ z)
            evals, evecs = evals.flip(0)[:k], (q @ rot).flip(1)[:, :k]
            sq = sq / count
        if not float(evals[0]) > FLOAT32_RESOLVED:
            raise ValueError(
                f"the data are constant (largest variance {float(evals[0]):.1e}), or too small "
                "for float32 products: PCA needs varying data; rescale it or fit on other data"
            )
        weak = int((evals <= default_rank_tol(d) * float(evals[0])).sum())
        if weak and self.whiten:
            warnings.warn(
                f"the last {weak} of the {k} components have variance below the statistics' "
                "precision, so their whitened outputs are rounding noise; ask for fewer "
                "components or pass whiten=False",
                stacklevel=2,
            )
        # deterministic orientation: largest-magnitude coefficient positive
        sign = torch.sign(evecs.gather(0, evecs.abs().argmax(0, keepdim=True)))
        self.mean.copy_(mean)
        self.components.copy_((evecs * sign).T)
        self.explained_variance.copy_(evals.clamp_min(0))
        self.total_variance.copy_(sq)
        self._mark_fitted()
        return self

    def forward(self, x: Tensor) -> Tensor:
        if not self.is_fitted:
            raise NotFittedError("PrincipalComponents is not fitted: call fit() first")
        x = feature_input(x, self.in_features, type(self).__name__, self.components.dtype)
        if x.dtype == torch.float64:
            y = F.linear(x - self.mean.double(), self.components.double())
        else:
            y = F.linear(x - self.mean, self.components)
        if self.whiten:
            y = y / self.explained_variance.clamp_min(1e-12).sqrt()
        return y

    def extra_repr(self) -> str:
        return (
            f"in_features={self.in_features}, n_components={self.n_components}, "
            f"whiten={self.whiten}"
        )


def _finite(moments: Tensor) -> Tensor:
    if not torch.isfinite(moments).all():
        raise ValueError(
            "the data's second moments overflow float32 products; rescale the data, e.g. "
            "divide it by its standard deviation"
        )
    return moments
