"""The typed records (experiments.reporting.records) read every version kept in the repository."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from experiments.reporting.records import AnalysisSummary, Evaluation, StudyRecord
from experiments.runs.files import SEQUENTIAL_SCHEME

ROOT = Path(__file__).resolve().parents[1]


def stored(pattern: str) -> list[Path]:
    """The files of runs/ and reports/ in git whose name matches ``pattern``."""
    names = subprocess.run(
        ["git", "ls-files", "runs", "reports"], cwd=ROOT, capture_output=True, text=True
    ).stdout.split()
    return [ROOT / name for name in names if Path(name).match(pattern)]


def without_nulls(value):
    """A JSON value with its null members left out (a record writes an absent key)."""
    if isinstance(value, dict):
        return {k: without_nulls(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [without_nulls(v) for v in value]
    return value


KINDS = [
    (Evaluation, "evaluation.json"),
    (AnalysisSummary, "summary.json"),
    (StudyRecord, "study*.json"),
]


@pytest.mark.parametrize(("kind", "pattern"), KINDS)
def test_every_stored_record_reads_and_writes_back_the_same(kind, pattern, tmp_path):
    paths = stored(pattern)
    if not paths:
        pytest.skip(f"no {pattern} in this checkout")
    for path in paths:
        record, saved = kind.read(path), without_nulls(json.loads(path.read_text()))
        written = record.to_dict()  # what the file holds, defaults of missing keys added
        assert {key: written[key] for key in saved if key in written} == saved, path
        record.write(tmp_path / "copy.json")
        assert kind.read(tmp_path / "copy.json") == record


def test_the_stored_versions_are_all_read():
    paths = stored("evaluation.json")
    evaluations = [Evaluation.read(path) for path in paths]
    if not evaluations:
        pytest.skip("no evaluation.json in this checkout")
    schemes = {e.scheme for e in evaluations}
    assert SEQUENTIAL_SCHEME in schemes  # the first records, without "scheme"
    assert all(e.agent.mean > 0 and len(e.agent.lengths) == e.episodes for e in evaluations)
    assert any(e.agent.actions is None for e in evaluations)  # before action shares were kept
    for study in map(StudyRecord.read, stored("study*.json")):
        assert study.wall_s > 0 and all(s.status in ("ok", "failed") for s in study.steps.values())


def test_old_evaluation_takes_the_documented_defaults(tmp_path):
    path = tmp_path / "evaluation.json"
    agent = {"mean": 50.0, "min": 40, "max": 60, "lengths": [40, 60]}
    path.write_text(json.dumps({"env": "E", "model": "m.zip", "episodes": 2, "seed": 1000,
                                "policy": "stochastic", "agent": agent}))  # fmt: skip
    evaluation = Evaluation.read(path)
    assert evaluation.scheme == SEQUENTIAL_SCHEME and evaluation.agent_steps is None
    assert evaluation.random is None and evaluation.agent.actions is None
    assert evaluation.to_dict() == {**json.loads(path.read_text()), "scheme": SEQUENTIAL_SCHEME}


def test_a_study_record_of_fewer_keys_reads():
    record = StudyRecord.from_dict({"sessions": [{"cpus": 2, "wall_s": 60.0}], "steps": {}})
    assert record.scale is None and record.sessions[0].nodes is None and record.wall_s == 60.0


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("{", "not JSON"),
        ("[]", "a list, not a JSON object"),
        ('{"env": "E", "agent": {"mean": 1.0}}', "no 'episodes'"),
    ],
)
def test_a_damaged_record_is_a_value_error_naming_its_file(tmp_path, text, says):
    path = tmp_path / "evaluation.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=says) as caught:
        Evaluation.read(path)
    assert str(path) in str(caught.value)


def test_a_damaged_nested_entry_names_its_place(tmp_path):
    path = tmp_path / "summary.json"
    path.write_text(json.dumps({"extractor": "pca", "frames": 10, "heading": [], "position": {}}))
    with pytest.raises(ValueError, match="heading: a list"):
        AnalysisSummary.read(path)
    with pytest.raises(ValueError, match="sessions\\[0\\]: no 'cpus'"):
        StudyRecord.from_dict({"sessions": [{"wall_s": 1.0}]}, "s.json")
