"""Tensors derived from a module's weights (re-laid-out copies), cached until they change."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

__all__ = ["derived"]


def derived(owner: nn.Module, name: str, sources: tuple[Tensor, ...], build: Callable[[], Tensor]):
    """``build()``, cached on ``owner`` under ``name`` until one of ``sources`` changes.

    A change is a new storage or an in-place write (the tensor's version counter), so
    ``load_state_dict``, ``.to(device)`` and optimiser steps all invalidate it (writes through
    ``tensor.data`` bypass the version counter and are not seen). While autograd
    tracks a source the result is rebuilt on every call, so that gradients flow through it.
    The cache lives in the instance ``__dict__``: it is not a buffer and never saved.
    """
    if torch.is_grad_enabled() and any(t.requires_grad for t in sources):
        return build()
    key = tuple((t.data_ptr(), t._version, t.device) for t in sources)
    cached = owner.__dict__.get("_derived", {}).get(name)
    if cached is not None and cached[0] == key:
        return cached[1]
    value = build()
    owner.__dict__.setdefault("_derived", {})[name] = (key, value)
    return value
