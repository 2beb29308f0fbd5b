"""Model files and atomic writes: an interrupted save never leaves a half-written file."""

from __future__ import annotations

import os
import pickle
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch

__all__ = ["atomic_path", "load_model", "save_model"]


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    The temporary file keeps ``path``'s suffix (some writers, like SB3's, append one to names
    without it) and gets the permissions a new file would (``mkstemp`` makes it private). If
    the body raises, the temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_model(path: str | os.PathLike, kind: str, version: int, config: dict, state: dict) -> None:
    """Write a model file: a plain dict of its kind, version, config and tensors, atomically.

    The file holds no pickled code; :func:`load_model` reads it with ``weights_only=True``.
    """
    payload = {
        "format": kind,
        "version": version,
        "config": config,
        "state_dict": {k: v.detach().cpu() for k, v in state.items()},
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_model(
    path: str | os.PathLike, kind: str, version: int, map_location: Any = None
) -> tuple[dict, dict]:
    """Read a file written by :func:`save_model`: ``(config, state_dict)``.

    Raises FileNotFoundError for a missing file and ValueError, naming the problem, for a file
    that is not a torch-sfa model, is of another kind, or was written by a newer version.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no {kind} model file at {path}")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError) as err:
        raise ValueError(
            f"{path} is not a torch-sfa model file (could not read it as one: {err})"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != kind:
        found = payload.get("format") if isinstance(payload, dict) else None
        raise ValueError(f"{path} is not a {kind} file (its format: {found!r})")
    found = payload.get("version")
    if not isinstance(found, int) or found > version:
        raise ValueError(
            f"{path} has {kind} file version {found}; this torch-sfa reads up to version "
            f"{version}: upgrade torch-sfa"
        )
    return payload["config"], payload["state_dict"]
