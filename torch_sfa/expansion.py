"""Polynomial expansion: all monomials of degree 1 to ``degree`` of the input features."""

from __future__ import annotations

from itertools import combinations_with_replacement
from math import comb

import torch
import torch.nn.functional as F
from torch import Tensor, nn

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

    def __init__(self, in_features: int, degree: int = 2) -> None:
        super().__init__()
        if degree < 1:
            raise ValueError(f"degree must be at least 1, got {degree}")
        self.in_features, self.degree = in_features, degree
        self.out_features = expanded_features(in_features, degree)
        i, j = torch.triu_indices(in_features, in_features)
        self.register_buffer("pairs", i * in_features + j, persistent=False)
        # for each (i, j) of the full outer product: 1 + the index of its pair, 0 if j < i
        full_index = torch.zeros(in_features * in_features, dtype=torch.long)
        full_index[i * in_features + j] = torch.arange(1, len(i) + 1)
        self.register_buffer("full_index", full_index, persistent=False)
        for k in range(3, degree + 1):
            index = torch.tensor(list(combinations_with_replacement(range(in_features), k)))
            self.register_buffer(f"index{k}", index.reshape(-1, k), persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        if x.shape[-1] != self.in_features:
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

    def linear(self, x: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
        """``F.linear(self(x), weight, bias)``, without materialising the expansion.

        For degree 2 the quadratic part is ``sum_i x_i * (x[i:] @ W_i^T)``, where ``W_i`` are
        the weight columns of the products ``x_i x_j, j >= i``. Done in row blocks that stay
        in cache, this is about twice as fast on a CPU as expanding first.

        Shape:
            x (*, n), weight (m, out_features) -> (*, m).
        """
        rows, n = x[..., 0].numel(), self.in_features
        if self.degree != 2:
            return F.linear(self(x), weight, bias)
        if rows <= 4096:
            # small batches: the full outer product against the weights scattered onto it
            # (zero below the diagonal), which avoids gathering the pairs from the data
            quad = self._scattered(weight)
            outer = (x[..., :, None] * x[..., None, :]).flatten(-2)
            return F.linear(x, weight[:, :n], bias) + F.linear(outer, quad)
        flat = x.reshape(rows, n)
        starts = [n + i * n - i * (i - 1) // 2 for i in range(n + 1)]
        blocks = [weight[:, starts[i] : starts[i + 1]].T for i in range(n)]
        out = []
        for part in flat.split(8192):
            y = F.linear(part, weight[:, :n], bias)
            for i in range(n):
                y = y.addcmul(part[:, i : i + 1], part[:, i:] @ blocks[i])
            out.append(y)
        return torch.cat(out).reshape(*x.shape[:-1], weight.shape[0])

    def _scattered(self, weight: Tensor) -> Tensor:
        """(m, n * n): the pair weights placed on the full outer product, zero below it.

        Without autograd the result is cached until the weight changes (tracked by its
        version counter), since gathering it costs more than the whole product at batch 1.
        """
        n = self.in_features
        key = (weight.data_ptr(), weight._version, weight.device, weight.shape)
        if not (torch.is_grad_enabled() and weight.requires_grad):
            cached = self.__dict__.get("_scatter_cache")
            if cached is not None and cached[0] == key:
                return cached[1]
        padded = F.pad(weight[:, n:], (1, 0))  # column 0 is zero, for pairs j < i
        quad = padded.index_select(1, self.full_index)
        if not (torch.is_grad_enabled() and weight.requires_grad):
            self.__dict__["_scatter_cache"] = (key, quad)
        return quad

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, degree={self.degree}"
