"""The random-walk data file that ``envs.collect`` writes and every command reads.

One ``.npz`` (a zip of ``.npy`` members, readable by ``np.load``) holds, row ``t`` per frame:

==================  =====================  ===============================================
``observations``    (T, H, W, C) uint8     the frame the agent saw before acting
``positions``       (T, 2) float64         ground-truth (x, z)
``headings``        (T,) float64           ground-truth heading in [0, 2 pi)
``actions``         (T,) int64             the action taken at the frame
``episode_starts``  (T,) bool              the frame opened an episode: no temporal
                                           difference is taken from row t - 1 to row t
==================  =====================  ===============================================

and where the data came from: ``env_id`` (0-d str), ``seed`` (0-d int) and ``has_target``
(0-d bool: whether the environment places the red box; left out for ids this package does not
define). Files from before an entry existed lack it and still read.

    walk = read_dataset("data/starmaze_train.npz")            # RandomWalk
    frames = read_dataset(path, fields=("observations", "episode_starts")).observations
"""

from __future__ import annotations

import os
import sys
import uuid
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from envs.registration import ENVS

__all__ = [
    "FIELDS",
    "METADATA",
    "TURN_ACTIONS",
    "RandomWalk",
    "metadata",
    "read_dataset",
    "target_free_variant",
    "valid_turn_weight",
    "write_dataset",
]

FIELDS = ("observations", "positions", "headings", "actions", "episode_starts")
#: the provenance entries written beside :data:`FIELDS`
METADATA = ("env_id", "seed", "has_target")
#: the turning actions of the environments' action set (0 left, 1 right; 2 moves forward)
TURN_ACTIONS = (0, 1)
FORWARD_ACTION = 2
#: read unless asked otherwise; ``actions`` is optional (older files lack it)
REQUIRED = ("observations", "positions", "headings", "episode_starts")


@dataclass(frozen=True)
class RandomWalk:
    """The contents of a data file; fields not read are None.

    Attributes:
        observations: (T, H, W, C) uint8.
        positions: (T, 2) (x, z).
        headings: (T,) radians in [0, 2 pi).
        episode_starts: (T,) bool.
        actions: (T,) int, the action taken at each frame.
        env_id, seed, has_target: where the data came from (None when not recorded).
        path: the file it was read from.
    """

    observations: np.ndarray | None = None
    positions: np.ndarray | None = None
    headings: np.ndarray | None = None
    episode_starts: np.ndarray | None = None
    actions: np.ndarray | None = None
    env_id: str | None = None
    seed: int | None = None
    has_target: bool | None = None
    path: Path | None = None

    def __len__(self) -> int:
        for name in FIELDS:
            value = getattr(self, name)
            if value is not None:
                return len(value)
        return 0

    @property
    def input_shape(self) -> tuple[int, int, int]:
        """(C, H, W) of the channels-last observations."""
        _, h, w, c = self.observations.shape
        return c, h, w

    def turn_weights(self, weight: float) -> np.ndarray:
        """(T,) float64 per-frame weights: ``weight`` for the frames a turn reached, else 1.

        ``actions[t]`` is the action taken at frame t, so frame t + 1 was reached by a turn
        when ``actions[t]`` is one of :data:`TURN_ACTIONS`; the first frame of an episode was
        reached by a reset and keeps weight 1.
        """
        if not valid_turn_weight(weight):
            raise ValueError(f"the turn weight must be a positive number, got {weight}")
        if self.actions is None:
            raise ValueError(
                f"{self.path or 'the data'} records no actions, which turn weights "
                "(--turn-weight) need: collect it again with python -m envs.collect"
            )
        foreign = ~np.isin(self.actions, (*TURN_ACTIONS, FORWARD_ACTION))
        if foreign.any():
            first = int(np.argmax(foreign))
            raise ValueError(
                f"{self.path or 'the data'} records action {self.actions[first]} at frame "
                f"{first}, not one of this project's (0 left, 1 right, 2 forward): turn weights "
                "need the actions envs.collect records"
            )
        weights = np.ones(len(self.actions))
        weights[1:][np.isin(self.actions[:-1], TURN_ACTIONS)] = weight
        if self.episode_starts is not None:
            weights[np.asarray(self.episode_starts, bool)] = 1.0
        return weights


def valid_turn_weight(weight: float) -> bool:
    """Whether ``weight`` can weight turns: a positive, finite number."""
    return weight > 0 and bool(np.isfinite(weight))


def target_free_variant(env_id: str | None) -> str | None:
    """The id of the target-free environment with ``env_id``'s layout, or None if unknown."""
    info = next((e for e in ENVS if e.id == env_id), None)
    if info is None:
        return None
    return next(e.id for e in ENVS if e.entry_point == info.entry_point and not e.has_target)


def _warn_if_target_data(walk: RandomWalk) -> None:
    """Warn on stderr if the data was recorded with the red box placed.

    The paper fits and analyses representations on frames of the target-free variants; a box
    at a new place each episode adds a signal that is constant within episodes, hence very
    slow, and takes features from position and heading.
    """
    if not walk.has_target:
        return
    fix = target_free_variant(walk.env_id) or "the target-free variant of its layout"
    seed = f" --seed {walk.seed}" if walk.seed is not None else ""
    print(
        f"warning: {walk.path} was collected in {walk.env_id or 'an environment with a target'},"
        " which places the red box; hSFA and PCA are fitted and analysed on target-free frames,"
        f" as in the paper: collect them with python -m envs.collect --env {fix}{seed} --out ...",
        file=sys.stderr,
    )


def read_dataset(
    path: str | Path,
    max_frames: int | None = None,
    fields: Sequence[str] = REQUIRED,
    warn_target: bool = True,
) -> RandomWalk:
    """Read ``fields`` (and ``actions`` where recorded) of the first ``max_frames`` rows.

    Raises FileNotFoundError for a missing file (naming the command that makes it) and
    ValueError for a file that is not a random-walk data file or lacks a requested field.
    With ``warn_target``, data recorded with the red box placed gets a warning on stderr.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a folder, not a data file: name an .npz of envs.collect")
    if not path.is_file():
        raise FileNotFoundError(
            f"no data at {path}: collect it with python -m envs.collect --env ENV_ID --out "
            f"{path} (the target-free environment of the layout, e.g. MiniWorld-StarMaze-v0)"
        )
    unknown = set(fields) - set(FIELDS)
    if unknown:
        raise ValueError(f"unknown fields {sorted(unknown)}; a data file has {', '.join(FIELDS)}")
    if max_frames is not None and max_frames < 1:
        raise ValueError(f"max_frames must be positive, got {max_frames}")
    rows = slice(None, max_frames)
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path} is not an .npz data file (not a zip archive); collect it again")
    damaged = (OSError, zipfile.BadZipFile, EOFError, ValueError)  # what np.load raises
    try:
        data = np.load(path, allow_pickle=False)
    except damaged as err:
        raise ValueError(f"{path} is not a readable .npz data file ({err})") from err
    with data:
        missing = set(fields) - set(data.files)
        if missing:
            raise ValueError(
                f"{path} lacks {sorted(missing)}; it is not a data file of envs.collect"
            )
        wanted = [*fields, *(["actions"] if "actions" in data.files else [])]
        try:
            arrays = {key: data[key][rows] for key in dict.fromkeys(wanted)}
            meta = {key: data[key][()] for key in METADATA if key in data.files}
        except damaged as err:
            raise ValueError(f"{path} is damaged ({err}); collect it again") from err
    _check_shapes(path, arrays)
    walk = RandomWalk(
        **arrays,
        env_id=str(meta["env_id"]) if "env_id" in meta else None,
        seed=int(meta["seed"]) if "seed" in meta else None,
        has_target=bool(meta["has_target"]) if "has_target" in meta else None,
        path=path,
    )
    if warn_target:
        _warn_if_target_data(walk)
    return walk


_ROW_SHAPES = {"positions": (2,), "headings": (), "episode_starts": (), "actions": ()}


def _check_shapes(path: Path, arrays: dict[str, np.ndarray], fix: str = "") -> None:
    """Raise ValueError naming the first field whose shape or length is not a data file's,
    and ``fix`` (by default what to do with a file that was read)."""
    observations = arrays.get("observations")
    if observations is not None and (observations.ndim != 4 or observations.dtype != np.uint8):
        raise ValueError(
            f"{path}: expected (T, H, W, C) uint8 observations, got {observations.shape} "
            f"{observations.dtype}"
        )
    for name, row in _ROW_SHAPES.items():
        value = arrays.get(name)
        if value is not None and value.shape[1:] != row:
            expected = "(T, " + ", ".join(map(str, row)) + ")" if row else "(T,)"
            raise ValueError(
                f"{path}: expected {expected} {name}, got shape {value.shape}; "
                f"{fix or 'it is not a data file of envs.collect'}"
            )
    lengths = {name: len(value) for name, value in arrays.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError(
            f"{path}: its fields differ in length ({lengths}); "
            f"{fix or 'it is damaged: collect it again'}"
        )


def metadata(env_id: str, seed: int) -> dict[str, np.ndarray]:
    """The provenance entries of data collected in ``env_id`` with ``seed``."""
    meta = {"env_id": np.array(env_id), "seed": np.array(seed, np.int64)}
    info = next((e for e in ENVS if e.id == env_id), None)
    if info is not None:  # unknown for upstream Miniworld ids
        meta["has_target"] = np.array(info.has_target)
    return meta


def write_dataset(
    path: str | Path,
    arrays: dict[str, np.ndarray],
    overwrite: bool = False,
    compresslevel: int = 1,
) -> None:
    """Write ``arrays`` to a deflate-compressed ``.npz`` via a temporary file and a rename.

    The file reads with ``np.load`` like one from ``np.savez_compressed`` (which always uses
    zlib level 6: four times slower here for a third smaller files). An interrupted write
    leaves no partial ``path`` behind. Raises FileExistsError if ``path`` exists and
    ``overwrite`` is False.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True (--overwrite) to replace it")
    if not 0 <= compresslevel <= 9:
        raise ValueError(f"compresslevel must be in 0..9, got {compresslevel}")
    fields = {k: np.asanyarray(v) for k, v in arrays.items() if k in FIELDS}
    _check_shapes(path, fields, "nothing was written")
    path.parent.mkdir(parents=True, exist_ok=True)
    # A hidden name next to the target, so that the rename stays on one file system.
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp")
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=compresslevel) as zf:
            for key, array in arrays.items():
                with zf.open(f"{key}.npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, np.asanyarray(array), allow_pickle=False)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
