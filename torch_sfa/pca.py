"""Principal component analysis in closed form, the baseline beside SFA."""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .sfa import NotFittedError, as_signal_chunks
from .statistics import symmetric_gram

__all__ = ["PrincipalComponents"]


class PrincipalComponents(nn.Module):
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
        if n_components > in_features:
            raise ValueError(f"n_components={n_components} exceeds in_features={in_features}")
        self.in_features, self.n_components, self.whiten = in_features, n_components, whiten
        self.exact_max_dim, self.n_iter, self.seed = exact_max_dim, n_iter, seed
        self.register_buffer("mean", torch.zeros(in_features))
        self.register_buffer("components", torch.zeros(n_components, in_features))
        self.register_buffer("explained_variance", torch.zeros(n_components))
        self.register_buffer("total_variance", torch.zeros((), dtype=torch.float64))
        self.register_buffer("fitted", torch.tensor(False))

    @property
    def is_fitted(self) -> bool:
        return bool(self.fitted)

    @property
    def explained_variance_ratio(self) -> Tensor:
        """(n_components,) fraction of the total variance each component explains."""
        return self.explained_variance / self.total_variance.float()

    def _chunks(self, x: Any):
        device = self.mean.device
        for chunk, _, _ in as_signal_chunks(x):
            if chunk.ndim != 2 or chunk.shape[1] != self.in_features:
                raise ValueError(
                    f"expected (N, {self.in_features}) data, got shape {tuple(chunk.shape)}"
                )
            for i in range(0, chunk.shape[0], 1024):
                part = chunk[i : i + 1024].to(device=device, dtype=torch.float32)
                if not torch.isfinite(part).all():
                    raise ValueError("data contain NaN or inf; clean the data before fitting")
                yield part

    @torch.no_grad()
    def fit(self, x: Any) -> PrincipalComponents:
        """Fit on (N, D) data: an array, a tensor or a re-iterable of (n, D) chunks."""
        d, k = self.in_features, self.n_components
        dev = self.mean.device
        count, total = 0, torch.zeros(d, dtype=torch.float64, device=dev)
        sq = torch.zeros((), dtype=torch.float64, device=dev)
        for part in self._chunks(x):
            count += part.shape[0]
            total += part.sum(0, dtype=torch.float64)
        if count <= k:
            raise ValueError(f"PCA of {k} components needs more than {k} samples, got {count}")
        mean = total / count
        mean32 = mean.float()
        if d <= self.exact_max_dim:
            gram = torch.zeros(d, d, dtype=torch.float64, device=dev)
            for part in self._chunks(x):
                gram += symmetric_gram(part - mean32).double()
            cov = gram / count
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
                    xc = part - mean32
                    z += (xc.T @ (xc @ q32)).double()
                    if it == 0:
                        sq += xc.double().pow(2).sum()
                z /= count
                if it < self.n_iter:
                    q = torch.linalg.qr(z).Q
            # Rayleigh-Ritz on the final subspace: q^T C q from z = C q
            evals, rot = torch.linalg.eigh(q.T @ z)
            evals, evecs = evals.flip(0)[:k], (q @ rot).flip(1)[:, :k]
            sq = sq / count
        # deterministic orientation: largest-magnitude coefficient positive
        sign = torch.sign(evecs.gather(0, evecs.abs().argmax(0, keepdim=True)))
        self.mean.copy_(mean)
        self.components.copy_((evecs * sign).T)
        self.explained_variance.copy_(evals.clamp_min(0))
        self.total_variance.copy_(sq)
        self.fitted.fill_(True)
        return self

    def forward(self, x: Tensor) -> Tensor:
        if not self.is_fitted:
            raise NotFittedError("PrincipalComponents is not fitted: call fit() first")
        y = F.linear(x - self.mean, self.components)
        if self.whiten:
            y = y / self.explained_variance.clamp_min(1e-12).sqrt()
        return y

    def extra_repr(self) -> str:
        return (
            f"in_features={self.in_features}, n_components={self.n_components}, "
            f"whiten={self.whiten}"
        )
