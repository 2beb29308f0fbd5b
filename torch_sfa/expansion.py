"""Polynomial expansion: all monomials of degree 1 to ``degree`` of the input features."""

from __future__ import annotations

from itertools import combinations_with_replacement
from math import comb

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import Tensor, nn

from .checks import check_count

__all__ = ["QuadraticExpansion", "expanded_features"]


def expanded_features(in_features: int, degree: int) -> int:
    """Number of monomials of degree 1..``degree`` in ``in_features`` variables."""
    return sum(comb(in_features + k - 1, k) for k in range(1, degree + 1))


class QuadraticExpansion(nn.Module):
    """All monomials of degree 1 and 2 (or up to ``degree``) of the last axis.

    Output order: the inputs themselves, then the products ``x_i x_j`` for ``i <= j`` in
    lexicographic order, then the degree-3 monomials, and so on. For 32 inputs and degree 2
    that is 32 + 528 = 560 outputs.

    Shape:
        input (*, n) -> output (*, expanded_features(n, degree)).
    """

    #: rows per block in :meth:`linear` (its temporary is block_rows * (n + 1) * m floats)
    block_rows = 1024

    def __init__(self, in_features: int, degree: int = 2) -> None:
        super().__init__()
        in_features = check_count(in_features, "in_features")
        degree = check_count(degree, "degree")
        self.in_features, self.degree = in_features, degree
        self.out_features = expanded_features(in_features, degree)
        i, j = torch.triu_indices(in_features, in_features)
        self.register_buffer("pairs", i * in_features + j, persistent=False)
        i1, j1 = torch.triu_indices(in_features + 1, in_features + 1)
        self.register_buffer("triangle", i1 * (in_features + 1) + j1, persistent=False)
        for k in range(3, degree + 1):
            index = torch.tensor(list(combinations_with_replacement(range(in_features), k)))
            self.register_buffer(f"index{k}", index.reshape(-1, k), persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        if not isinstance(x, Tensor):
            raise TypeError(
                f"QuadraticExpansion expects a torch.Tensor, got {type(x).__name__}; pass "
                "torch.as_tensor(x)"
            )
        if x.ndim == 0 or x.shape[-1] != self.in_features:
            raise ValueError(f"expected {self.in_features} features, got {x.shape[-1]}")
        n = self.in_features
        if self.degree == 2 and x[..., 0].numel() > 4096:
            # big batches: x_i * (x_i, ..., x_n) for each i, written as contiguous slices
            # (about 3x faster than a gather of all pairs)
            if torch.is_grad_enabled() and x.requires_grad:
                return torch.cat([x] + [x[..., i : i + 1] * x[..., i:] for i in range(n)], -1)
            out = x.new_empty(*x.shape[:-1], self.out_features)
            out[..., :n] = x
            start = n
            for i in range(n):
                torch.mul(x[..., i : i + 1], x[..., i:], out=out[..., start : start + n - i])
                start += n - i
            return out
        # small batches: one outer product and one gather, few kernel launches
        terms = [x]
        if self.degree >= 2:
            terms.append((x[..., :, None] * x[..., None, :]).flatten(-2)[..., self.pairs])
        for k in range(3, self.degree + 1):
            terms.append(x[..., getattr(self, f"index{k}")].prod(-1))
        return torch.cat(terms, dim=-1)

    def linear(
        self, x: Tensor, weight: Tensor, bias: Tensor | None = None, folded: Tensor | None = None
    ) -> Tensor:
        """``F.linear(self(x), weight, bias)``, without materialising the expansion.

        For degree 2, with ``x~ = [1, x]``, output k is the quadratic form ``x~^T M_k x~`` of
        an upper triangular ``M_k`` that holds its bias, linear and pair weights. That is one
        matrix product ``x~ @ [M_1 ... M_m]`` and one batched dot with ``x~``: three kernels,
        done in blocks of :attr:`block_rows` rows that stay in cache.

        Args:
            folded: ``self.fold(weight, bias)`` computed beforehand (it costs more than the
                product at batch 1); built here when None.

        Shape:
            x (*, n), weight (m, out_features) -> (*, m).
        """
        n = self.in_features
        if self.degree != 2:
            return F.linear(self(x), weight, bias)
        if folded is None:
            folded = self.fold(weight, bias)
        flat = F.pad(x.reshape(-1, n), (1, 0), value=1.0)
        out = [
            torch.bmm(part[:, None, :], (part @ folded).view(len(part), n + 1, -1))
            for part in flat.split(self.block_rows)
        ]
        y = out[0] if len(out) == 1 else torch.cat(out)
        return y.view(*x.shape[:-1], weight.shape[0])

    def fold(self, weight: Tensor, bias: Tensor | None = None) -> Tensor:
        """(n + 1, (n + 1) * m): ``P[b, a * m + k] = M_k[a, b]`` for :meth:`linear` (degree 2).

        ``M_k`` holds output k's bias at (0, 0), its linear weights in row 0 and its pair
        weights above the diagonal of the rest. Differentiable in ``weight`` and ``bias``.
        """
        n, m = self.in_features, weight.shape[0]
        # [bias, linear, pairs] are the upper triangle of x~ x~^T in row-major order
        b = weight.new_zeros(m) if bias is None else bias
        values = torch.cat([b[:, None], weight], 1)
        folded = weight.new_zeros(m, (n + 1) ** 2).index_copy(1, self.triangle, values)
        return rearrange(folded, "k (a b) -> b (a k)", a=n + 1).contiguous()

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, degree={self.degree}"
