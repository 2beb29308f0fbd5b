"""Model files and atomic writes: an interrupted save never leaves a half-written file."""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "ModelFileError",
    "atomic_path",
    "checksum",
    "file_sha256",
    "load_model",
    "load_module",
    "save_model",
]


class ModelFileError(ValueError):
    """A model file that is damaged, incomplete, foreign or too new; the message names it."""


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    The temporary file keeps ``path``'s suffix (some writers, like SB3's, append one to names
    without it) and gets the permissions a new file would (``mkstemp`` makes it private). If
    the body raises, the temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"cannot write {str(path)!r}: it is a folder; name a file in it")
    for folder in path.parents:
        if folder.exists():
            if not folder.is_dir():
                raise NotADirectoryError(
                    f"cannot write {path}: {folder} is a file, not a folder; choose another path"
                )
            break
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    except OSError as err:  # /proc, /sys, read-only mounts, no permission
        raise type(err)(
            err.errno, f"cannot write {path}: cannot create files in {path.parent}"
        ) from None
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


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes (hex), read in blocks of 1 MiB."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def checksum(config: dict, state: dict[str, torch.Tensor]) -> str:
    """SHA-256 of a model's config (as sorted JSON) and of every tensor's name, dtype, shape
    and bytes, in name order."""
    digest = hashlib.sha256(json.dumps(config, sort_keys=True).encode())
    for name in sorted(state):
        tensor = state[name].detach().cpu().contiguous()
        digest.update(f"{name}:{tensor.dtype}:{tuple(tensor.shape)}".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def save_model(path: str | os.PathLike, kind: str, version: int, config: dict, state: dict) -> None:
    """Write a model file: a plain dict of its kind, version, config, tensors and their
    :func:`checksum`, atomically.

    The file holds no pickled code; :func:`load_model` reads it with ``weights_only=True``.
    """
    tensors = {k: v.detach().cpu() for k, v in state.items()}
    payload = {
        "format": kind,
        "version": version,
        "config": config,
        "state_dict": tensors,
        "checksum": checksum(config, tensors),
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_model(
    path: str | os.PathLike,
    kind: str,
    version: int,
    map_location: Any = None,
    checksum_from: int = 2,
) -> tuple[dict, dict]:
    """Read a file written by :func:`save_model`: ``(config, state_dict)``.

    Raises FileNotFoundError for a missing file and :class:`ModelFileError`, naming the file
    and the problem, for one that cannot be read, is not a torch-sfa model, is of another
    kind, was written by a newer version, or whose contents do not match their checksum
    (required from file version ``checksum_from`` on; older files have none).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no {kind} model file at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch.load fails in many ways on damaged or foreign files
        if isinstance(err, pickle.UnpicklingError) and "Unsupported global" in str(err):
            raise ModelFileError(  # a file of arbitrary Python objects, which it refuses
                f"{path} holds pickled Python objects (torch.save of a whole module?), not a "
                f"{kind} file: load it with the code that wrote it, and save models with "
                "model.save(path)"
            ) from None
        reason = str(err).strip().splitlines()[0] if str(err).strip() else ""
        raise ModelFileError(
            f"{path} is not a readable torch-sfa model file ({type(err).__name__}: {reason}); "
            "if it was one, it is damaged: fit or copy it again"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != kind:
        found = payload.get("format") if isinstance(payload, dict) else None
        raise ModelFileError(f"{path} is not a {kind} file (its format: {found!r})")
    found = payload.get("version")
    if isinstance(found, bool) or not isinstance(found, int) or found < 1:
        raise ModelFileError(f"{path} has no valid file version ({found!r}); it is damaged")
    if found > version:
        raise ModelFileError(
            f"{path} has {kind} file version {found}; this torch-sfa reads up to version "
            f"{version}: upgrade torch-sfa"
        )
    config, state = payload.get("config"), payload.get("state_dict")
    if not isinstance(config, dict) or not isinstance(state, dict):
        raise ModelFileError(f"{path} lacks its config or tensors; it is damaged: write it again")
    if not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ModelFileError(f"{path} holds non-tensor state; it is damaged: write it again")
    saved = payload.get("checksum")
    if (found >= checksum_from or saved is not None) and saved != checksum(config, state):
        raise ModelFileError(
            f"{path} is damaged: its tensors or config do not match the checksum saved with "
            "them; fit or copy it again"
        )
    for name, tensor in state.items():
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise ModelFileError(f"{path} holds NaN or inf in {name}; it is damaged: fit it again")
    if map_location is not None:
        state = {k: v.to(map_location) for k, v in state.items()}
    return config, state


def load_module(
    path: str | os.PathLike,
    kind: str,
    version: int,
    from_config: Callable[[dict], torch.nn.Module],
    map_location: Any = None,
) -> Any:
    """:func:`load_model`, then ``from_config(config)`` with the tensors loaded into it.

    A config or tensors that do not make the module (missing entries, wrong shapes) raise
    :class:`ModelFileError` naming the file.
    """
    config, state = load_model(path, kind, version)  # built on the CPU, then moved
    try:
        module = from_config(config)
        expected = module.state_dict()
        for name, tensor in state.items():
            if name in expected and tensor.dtype != expected[name].dtype:
                raise TypeError(f"{name} is {tensor.dtype}, the model's is {expected[name].dtype}")
        module.load_state_dict(state)
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        lines = [line.strip() for line in str(err).splitlines() if line.strip()]
        reason = "; ".join(lines[:2])[:300]  # load_state_dict lists every mismatch
        raise ModelFileError(
            f"{path} does not describe a valid {kind} model ({type(err).__name__}: {reason}); "
            "it is damaged or was edited: fit it again"
        ) from None
    if getattr(module, "is_fitted", True) is False:
        raise ModelFileError(f"{path} holds a model that is not fitted: fit it again")
    return module.to(map_location) if map_location is not None else module
