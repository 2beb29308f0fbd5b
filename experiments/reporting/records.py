"""The JSON records that one command writes and others read, as typed dataclasses.

    evaluation = Evaluation.read(RunFiles(run).evaluation)    # experiments.evaluate's
    summary = AnalysisSummary.read(analysis_summary(folder))   # experiments.analyze's
    study = StudyRecord.read(runs / "study-medium.json")        # experiments.reproduce's
    rows = FinetuneComparison.read_all(results)                # hsfa_variants --finetune's

Each type is the one its writer writes with (``write``: atomic, through
:func:`torch_sfa.io.atomic_path`) and its readers read with (``read``), so no module reads
these files by raw keys. They live here, not in their writers, because the writers
(``experiments.evaluate``, ``experiments.analyze``) and the main reader
(``experiments.report``) are commands, and no command imports another
(tests/test_imports.py); the study record's writer, :class:`experiments.study.executor.StudyLog`,
is a library module but shares the rule to keep the three together.

``read`` accepts every version of a record that was ever written (tests/test_records.py
reads each one kept in the repository): a key that older versions lack reads as its
field's default, documented on the field, and a key this module does not know is kept in
``extra`` and written back unchanged. A file that is not JSON, not an object, or lacks a
key every version has raises ValueError naming the file.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, NamedTuple, TypeVar

from experiments.runs.files import SEQUENTIAL_SCHEME
from torch_sfa.io import atomic_path

__all__ = [
    "AnalysisSummary",
    "AtLimit",
    "BoxReadout",
    "Evaluation",
    "FinetuneComparison",
    "HeadingReadout",
    "LayerReadout",
    "PolicyEpisodes",
    "PositionReadout",
    "RoomReadout",
    "Session",
    "StepOutcome",
    "StudyRecord",
]

R = TypeVar("R")


def _from_dict(cls: type[R], data: Any, where: str, nested: dict[str, Callable] | None = None) -> R:
    """``cls`` from a JSON object: known keys to fields (``nested`` converts some), the
    others to ``extra`` where ``cls`` has it; ValueError (naming ``where``) for a value that
    is not an object or lacks a field without a default."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: a {type(data).__name__}, not a JSON object")
    names = {f.name for f in dataclasses.fields(cls)} - {"extra"}
    required = [
        f.name
        for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    missing = [name for name in required if name not in data]
    if missing:
        raise ValueError(f"{where}: no {', '.join(repr(m) for m in missing)}")
    convert = nested or {}
    known = {
        key: convert[key](value, f"{where}, {key}")
        if key in convert and value is not None
        else value
        for key, value in data.items()
        if key in names
    }
    if "extra" in {f.name for f in dataclasses.fields(cls)}:
        known["extra"] = {key: value for key, value in data.items() if key not in names}
    return cls(**known)


def _to_dict(record: Any) -> dict[str, Any]:
    """The JSON object of a record: its fields in order (None ones left out: absent, but for
    those its ``WRITTEN_NULL`` names, which its writer writes as null), nested records as
    objects, then ``extra``."""
    data: dict[str, Any] = {}
    nulls = getattr(record, "WRITTEN_NULL", ())
    for f in dataclasses.fields(record):
        value = getattr(record, f.name)
        if f.name == "extra" or (value is None and f.name not in nulls):
            continue
        data[f.name] = _plain(value)
    return data | getattr(record, "extra", {})


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return _to_dict(value)
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _read_json(path: Path) -> Any:
    """The JSON in ``path`` (FileNotFoundError if missing); ValueError naming it if damaged."""
    text = Path(path).read_text()
    try:
        return json.loads(text)
    except ValueError as err:
        raise ValueError(f"{path}: not JSON ({err})") from None


def _write_json(path: Path, data: dict[str, Any], indent: int) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=indent) + "\n")


def _list_of(cls: type[R]) -> Callable[[Any, str], list[R]]:
    def convert(values: Any, where: str) -> list[R]:
        if not isinstance(values, list):
            raise ValueError(f"{where}: a {type(values).__name__}, not a list")
        return [_from_dict(cls, v, f"{where}[{i}]") for i, v in enumerate(values)]

    return convert


# ---- evaluation.json: experiments.evaluate ----------------------------------------------


@dataclass(frozen=True, kw_only=True)
class PolicyEpisodes:
    """One policy's episodes in evaluation.json (its "agent" or "random" entry)."""

    mean: float
    #: the shortest and longest episode (None: not recorded)
    min: int | None = None
    max: int | None = None
    #: share of each action by name (None: a record of before they were kept)
    actions: dict[str, float] | None = None
    #: every episode's length (None: not recorded)
    lengths: list[int] | None = None
    #: where each episode ended, [x, z] (None: not recorded, or an environment without "pos")
    end_positions: list[list[float]] | None = None
    #: whether each episode ended in the room it began in (None: not recorded)
    ended_in_start_room: list[bool] | None = None
    #: whether the box stood in the room each episode began in (None: not recorded, no box)
    box_in_start_room: list[bool] | None = None
    #: whether the box came into view in each episode (None: not recorded, no box)
    box_seen: list[bool] | None = None

    def at_limit(self, limit: int) -> AtLimit | None:
        """Of the recorded episodes, how many lasted ``limit`` steps (ran to the limit: an
        episode that found the target on its very last step counts too), how many of those
        ended in the room they began in, and, where the box's room is recorded, how many had
        the box in the room they began in and how many stayed there with the box elsewhere,
        and where that is recorded, how many saw the box (a box list of another length is
        not counted); None where lengths or end rooms are not recorded, or their lists
        disagree in length."""
        lengths, same = self.lengths, self.ended_in_start_room
        if lengths is None or same is None or len(lengths) != len(same):
            return None

        def recorded(flags: list[bool] | None) -> list[bool] | None:
            return None if flags is None or len(flags) != len(lengths) else flags

        home, seen = recorded(self.box_in_start_room), recorded(self.box_seen)
        failed = [i for i, length in enumerate(lengths) if length >= limit]
        stayed = sum(bool(same[i]) for i in failed)
        saw = None if seen is None else sum(bool(seen[i]) for i in failed)
        if home is None:
            return AtLimit(len(lengths), len(failed), stayed, saw=saw)
        boxed = sum(bool(home[i]) for i in failed)
        stayed_away = sum(bool(same[i]) and not home[i] for i in failed)
        return AtLimit(len(lengths), len(failed), stayed, boxed, stayed_away, saw)


class AtLimit(NamedTuple):
    """:meth:`PolicyEpisodes.at_limit`: episodes recorded, those that ran to the limit, those
    of them that ended in the room they began in, and (None: not recorded) those of them
    with the box in the room they began in, those that ended there with the box elsewhere,
    and those in which the box came into view."""

    episodes: int
    failed: int
    stayed: int
    boxed: int | None = None
    stayed_away: int | None = None
    saw: int | None = None


@dataclass(frozen=True, kw_only=True)
class Evaluation:
    """evaluation.json: ``experiments.evaluate``'s episodes of a run's agent.

    Written by ``python -m experiments.evaluate`` into ``RunFiles.evaluation``; read by
    ``experiments.report`` (the runs table) and by the evaluation itself (what it would
    replace).
    """

    #: the environment id, the agent's file, the first episode's seed, "stochastic" or
    #: "deterministic" (None: not recorded; every stored record has them)
    env: str | None = None
    model: str | None = None
    episodes: int
    seed: int | None = None
    policy: str | None = None
    #: how the episodes were seeded (missing: SEQUENTIAL_SCHEME, the first records')
    scheme: str = SEQUENTIAL_SCHEME
    #: environments that played them (None: not recorded, one)
    n_envs: int | None = None
    #: the agent's file name, model.zip or a checkpoint (None: not recorded)
    agent_file: str | None = None
    #: the agent's training steps (None: not recorded)
    agent_steps: int | None = None
    #: the algorithm that trained it, an ``--algo`` name (None: not recorded, "ppo")
    algorithm: str | None = None
    #: the random baseline's cache file (None: no random policy played)
    random_cache: str | None = None
    agent: PolicyEpisodes
    #: the random policy's episodes (None: --no-random)
    random: PolicyEpisodes | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: Any, where: str = "evaluation") -> Evaluation:
        episodes = _record(PolicyEpisodes)
        return _from_dict(cls, data, where, {"agent": episodes, "random": episodes})

    @classmethod
    def read(cls, path: Path) -> Evaluation:
        """The evaluation in ``path``; ValueError naming it if damaged."""
        return cls.from_dict(_read_json(path), str(path))

    def to_dict(self) -> dict[str, Any]:
        return _to_dict(self)

    def write(self, path: Path) -> None:
        _write_json(path, self.to_dict(), indent=2)


def _record(cls: type[R]) -> Callable[[Any, str], R]:
    """A ``nested`` converter of ``_from_dict``: a JSON object to a ``cls``."""
    return lambda value, where: _from_dict(cls, value, where)


# ---- summary.json: experiments.analyze --------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class HeadingReadout:
    """summary.json's "heading": the linear (and kNN) heading read-out's errors, degrees."""

    mean_error_deg: float
    median_error_deg: float
    #: the kNN read-out's (None: a summary of before it was made)
    knn_mean_error_deg: float | None = None
    knn_median_error_deg: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class PositionReadout:
    """summary.json's "position": R² and mean error of the linear and kNN position maps."""

    r2_linear: float
    r2_knn: float
    mean_error_linear: float
    mean_error_knn: float
    mean_error_constant: float
    #: the kNN read-out's neighbours (None: not recorded)
    knn_neighbors: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class RoomReadout:
    """summary.json's "room": the balanced accuracy of the logistic and kNN room read-outs
    (``experiments.analysis.decoding.decode_room``), the rooms scored and their frames."""

    balanced_accuracy_linear: float
    balanced_accuracy_knn: float
    chance: float
    #: indices in the layout's ``env.rooms``, and the test frames in each
    rooms: list[int]
    frames: list[int]
    #: the share of each room's frames the logistic regression names right (None: a room
    #: without evaluation frames; the list None: a summary of before it was recorded)
    recall_linear: list[float | None] | None = None
    knn_neighbors: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class BoxReadout:
    """summary.json's "box": how far the red box in view moves the features
    (``experiments.analysis.decoding.box_sensitivity`` on ``envs.box_views`` of ``task``)."""

    task: str
    views: int
    change: float
    test_distance: float
    #: change / test_distance (None: the test set's features are all equal)
    ratio: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class LayerReadout:
    """One row of summary.json's "heading_by_layer" (``--per-layer``)."""

    layer: int
    n_values: int
    mean_error_deg: float
    median_error_deg: float
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class AnalysisSummary:
    """summary.json: what ``experiments.analyze`` read out of a set of features.

    Written by ``python -m experiments.analyze`` into ``analysis_summary(out)``; read by
    ``experiments.report`` (the representations section). The fields are what readers use;
    the rest of the summary (delta values, PCA shares, timings, ...) is kept in ``extra``.
    """

    extractor: str
    #: the model file or run analysed, and the test set (None: not recorded)
    model: str | None = None
    data: str | None = None
    env: str | None = None
    #: the layout's name (None: an environment outside experiments.registry.LAYOUTS)
    layout: str | None = None
    frames: int
    n_features: int | None = None
    heading: HeadingReadout
    position: PositionReadout
    #: the room read-out (None: no layout known, or a summary of before it was made)
    room: RoomReadout | None = None
    #: the box's effect on the features (None: not measured)
    box: BoxReadout | None = None
    #: features constant on the test set (None: none, or not counted)
    constant_features: int | None = None
    #: trace(C^-1 C_dot) / F of the whitened features (None: not computed)
    whitened_slowness: float | None = None
    #: figure file names by kind, relative to the summary's folder
    figures: dict[str, str] = field(default_factory=dict)
    #: an agent's training steps (None: a fitted model, not an agent's CNN)
    agent_steps: int | None = None
    #: a fine-tuned hSFA's fine-tuning summary (None: not fine-tuned)
    finetuned: Any = None
    #: the heading read-out from every layer (None: analysed without --per-layer)
    heading_by_layer: list[LayerReadout] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    #: what experiments.analyze writes as null when it has none (other None fields: absent)
    WRITTEN_NULL: ClassVar[tuple[str, ...]] = ("env", "layout", "room", "box", "whitened_slowness")

    @classmethod
    def from_dict(cls, data: Any, where: str = "summary") -> AnalysisSummary:
        nested = {
            "heading": _record(HeadingReadout),
            "position": _record(PositionReadout),
            "room": _record(RoomReadout),
            "box": _record(BoxReadout),
            "heading_by_layer": _list_of(LayerReadout),
        }
        return _from_dict(cls, data, where, nested)

    @classmethod
    def read(cls, path: Path) -> AnalysisSummary:
        """The summary in ``path``; ValueError naming it if damaged."""
        return cls.from_dict(_read_json(path), str(path))

    def to_dict(self) -> dict[str, Any]:
        return _to_dict(self)

    def write(self, path: Path) -> None:
        _write_json(path, self.to_dict(), indent=2)


# ---- study-<scale>.json: experiments.reproduce (experiments.study.executor.StudyLog) -----------


@dataclass(kw_only=True)
class Session:
    """One call of ``experiments.study.executor.execute``: its start, CPUs, nodes, wall time."""

    #: "YYYY-mm-dd HH:MM:SS" (None: not recorded)
    started: str | None = None
    cpus: int
    #: Ray nodes (None: not recorded)
    nodes: int | None = None
    wall_s: float
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(kw_only=True)
class StepOutcome:
    """How one step of a study ended (experiments.study.executor.StepResult, as recorded)."""

    status: str
    #: its wall time, the node it ran on, when it finished (None: not recorded)
    seconds: float | None = None
    node: str | None = None
    finished: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(kw_only=True)
class StudyRecord:
    """study-<scale>.json beside a study's runs: its scale, how each step ended, its sessions.

    Written by ``experiments.study.executor.StudyLog`` (``python -m experiments.reproduce``) after
    every step; read by ``experiments.report`` (the note under a study's table).
    """

    #: the experiments.study.plan scale's name (None: not recorded)
    scale: str | None = None
    #: how the scale is reduced from the paper's study (None: it is not, or not recorded)
    reduced: str | None = None
    sessions: list[Session] = field(default_factory=list)
    steps: dict[str, StepOutcome] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: Any, where: str = "study record") -> StudyRecord:
        def steps(values: Any, at: str) -> dict[str, StepOutcome]:
            if not isinstance(values, dict):
                raise ValueError(f"{at}: a {type(values).__name__}, not a JSON object")
            return {k: _from_dict(StepOutcome, v, f"{at}, {k}") for k, v in values.items()}

        return _from_dict(cls, data, where, {"sessions": _list_of(Session), "steps": steps})

    @classmethod
    def read(cls, path: Path) -> StudyRecord:
        """The study record in ``path``; ValueError naming it if damaged."""
        return cls.from_dict(_read_json(path), str(path))

    def to_dict(self) -> dict[str, Any]:
        return _to_dict(self)

    def write(self, path: Path) -> None:
        _write_json(path, self.to_dict(), indent=1)

    @property
    def wall_s(self) -> float:
        """The study's wall time: its sessions' summed."""
        return sum(s.wall_s for s in self.sessions)


@dataclass
class FinetuneComparison:
    """A row of ``experiments.hsfa_variants --finetune``: the closed-form fit of ``frames``
    training frames (on their first 90 %) and its fine-tuned copy, each scored on a test set
    (``experiments.hsfa_variants.score``'s read-outs), with the fine-tuning's time."""

    train: str
    test: str
    frames: int
    closed_form: dict[str, Any]
    finetuned: dict[str, Any]
    finetune_seconds: float
    finetune_result: dict[str, Any]
    machine: str = ""
    threads: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def read_all(cls, path: Path) -> list[FinetuneComparison]:
        """The fine-tuned rows of a results file (its closed-form-only rows are left out);
        ValueError naming the file if it is not one."""
        rows = _read_json(path)
        if not isinstance(rows, list):
            raise ValueError(f"{path}: not a list of experiments.hsfa_variants rows")
        return [
            _from_dict(cls, row, f"{path} row {i}")
            for i, row in enumerate(rows)
            if isinstance(row, dict) and row.get("finetune") is True
        ]

    def change(self, key: str = "test_whitened_slowness") -> float | None:
        """The fine-tuned value of ``key`` relative to the closed form's (-0.1: 10 % lower)."""
        before, after = self.closed_form.get(key), self.finetuned.get(key)
        return None if not before or after is None else after / before - 1
