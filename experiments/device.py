"""The ``--device`` option of the commands: a torch device that exists on this machine."""

from __future__ import annotations

import argparse

import torch

__all__ = ["torch_device"]


def torch_device(name: str) -> str:
    """argparse ``type``: ``name`` if torch can use it here ("auto": CUDA if present, else CPU).

    Raises ``argparse.ArgumentTypeError`` naming the fix for a device this machine lacks, so
    that a run meant for a GPU does not fall back to the CPU unnoticed.
    """
    if name == "auto":
        return name
    try:
        device = torch.device(name)
    except RuntimeError as err:
        raise argparse.ArgumentTypeError(
            f"{name!r} is not a torch device ({err}); use cpu, cuda, cuda:N or auto"
        ) from None
    if device.type == "cuda":
        count = torch.cuda.device_count()
        if count == 0:
            raise argparse.ArgumentTypeError(
                f"{name}: this machine has no CUDA device (torch {torch.__version__}); use "
                "--device cpu, or auto to take a GPU where there is one"
            )
        if device.index is not None and device.index >= count:
            raise argparse.ArgumentTypeError(
                f"{name}: this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}"
            )
    elif device.type not in ("cpu", "mps") or (
        device.type == "mps" and not torch.backends.mps.is_available()
    ):
        raise argparse.ArgumentTypeError(f"{name}: not available here; use --device cpu or auto")
    return name
