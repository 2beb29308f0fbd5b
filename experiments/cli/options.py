"""argparse types shared by the commands: a device this machine has, counts, seeds, outputs."""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

import torch

__all__ = [
    "held_out_fraction",
    "non_negative_float",
    "non_negative_int",
    "output_file",
    "output_folder",
    "positive_float",
    "positive_int",
    "random_seed",
    "resolve_device",
    "torch_device",
]


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None


def positive_int(text: str) -> int:
    """argparse ``type``: an integer >= 1."""
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def non_negative_int(text: str) -> int:
    """argparse ``type``: an integer >= 0."""
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {value}")
    return value


def non_negative_float(text: str) -> float:
    """argparse ``type``: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def positive_float(text: str) -> float:
    """argparse ``type``: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text}")
    return value


def held_out_fraction(text: str) -> float:
    """argparse ``type``: a share of the frames above 0 and at most 0.5."""
    value = positive_float(text)
    if value > 0.5:
        raise argparse.ArgumentTypeError(f"must be at most 0.5 (a share of the frames), got {text}")
    return value


def random_seed(text: str) -> int:
    """argparse ``type``: a seed numpy and gymnasium accept, 0 to 2**32 - 1."""
    value = _int(text)
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"a seed must be in 0 .. 2**32 - 1, got {value}")
    return value


def resolve_device(name: str) -> torch.device:
    """The device a ``torch_device`` value names ("auto": CUDA if present, else the CPU)."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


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


def _writable_place(path: Path) -> None:
    """Raise unless ``path`` can be created: its nearest existing ancestor is a writable folder."""
    for folder in path.absolute().parents:
        if folder.exists():
            if not folder.is_dir():
                raise argparse.ArgumentTypeError(f"{path}: {folder} is a file, not a folder")
            try:  # permissions alone miss /proc, read-only mounts and the like
                tempfile.TemporaryFile(dir=folder).close()
            except OSError as err:
                raise argparse.ArgumentTypeError(
                    f"{path}: cannot create files in {folder} ({err.strerror})"
                ) from None
            return


def output_file(text: str) -> Path:
    """argparse ``type``: a file path that can be written (not a folder, not under a file)."""
    path = Path(text)
    if not text or path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a folder; name a file in it")
    _writable_place(path)
    if path.is_file():
        try:  # an immutable or read-only file cannot be replaced, though its folder is writable
            open(path, "ab").close()
        except OSError as err:
            raise argparse.ArgumentTypeError(
                f"{path} cannot be replaced ({err.strerror}); choose another path"
            ) from None
    return path


def output_folder(text: str) -> Path:
    """argparse ``type``: a folder path that exists or can be created (not a file)."""
    path = Path(text)
    if not text:
        raise argparse.ArgumentTypeError("an empty folder name; name a folder")
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a file; name a folder")
    _writable_place(path / "x")  # the folder itself, or where it would be made
    return path
