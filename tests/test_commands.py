"""The study's command lines parse with their commands' own parsers, every step of every scale."""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import os
import shlex
from importlib import resources
from pathlib import Path

import pytest

from experiments import reproduce
from experiments.registry import EXTRACTORS, FITTED
from experiments.study import commands
from experiments.study import plan as study

_PARSERS: dict[str, argparse.ArgumentParser] = {}


def _parse(argv: list[str]) -> argparse.Namespace:
    """``argv`` (after ``python -m``) parsed by the ``build_parser()`` of the module it names."""
    if argv[0] not in _PARSERS:
        _PARSERS[argv[0]] = importlib.import_module(argv[0]).build_parser()
    try:
        return _PARSERS[argv[0]].parse_args(argv[1:])
    except SystemExit:
        pytest.fail(f"python -m {shlex.join(argv)} does not parse (its error is on stderr)")


def _every_option(tmp: Path) -> list[tuple[object, dict[str, object]]]:
    """Each command's function with every option set, none to its default."""
    calls: list[tuple[object, dict[str, object]]] = [
        (commands.collect, dict(env="MiniWorld-StarMaze-v0", steps=100, seed=3,
                                out=tmp / "c.npz", workers=2, overwrite=True, progress=False)),
        (commands.analyze, dict(extractor="hsfa", model=tmp / "m.pt", data=tmp / "d.npz",
                                out=tmp / "a", per_layer=True, frames=50, overwrite=True)),
        (commands.train, dict(env="MiniWorld-WallGap-v0", extractor="pca", steps=512, seed=4,
                              run_dir=tmp / "run", model=tmp / "m.pt",
                              precompute_features=True, resume=True, progress=False)),
        (commands.evaluate, dict(target=tmp / "run", episodes=7, seed=11, random=False,
                                 overwrite=True, device="cpu", progress=False)),
        (commands.report, dict(runs=[tmp / "r1", tmp / "r2"], out=tmp / "out.md",
                               analyses=tmp / "an", readouts=tmp / "ro", section="s",
                               extractors=["hsfa", "pca"], tasks=["WallGap"], seeds=[0, 2],
                               min_steps=9, paper_steps=True, paper_rows=["naturecnn"])),
    ]  # fmt: skip
    for extractor in FITTED:
        calls.append(
            (commands.fit, dict(extractor=extractor, data=tmp / "d.npz", out=tmp / "f.pt",
                                frames=10, overwrite=True))
        )  # fmt: skip
    return calls


def _stored(args: argparse.Namespace, name: str) -> object:
    """What the parser stored for the function's option ``name`` (``progress``: not
    ``no_progress``)."""
    found = vars(args)
    assert name in found or f"no_{name}" in found, f"the parser stores no {name!r}"
    return found[name] if name in found else not found[f"no_{name}"]


def _same(stored: object, given: object) -> bool:
    if isinstance(given, (list, tuple)):
        return isinstance(stored, (list, tuple)) and list(map(str, stored)) == list(map(str, given))
    return str(stored) == str(given)


def test_every_command_with_every_option_parses_into_the_options_of_its_names(
    tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    covered = set()
    for build, kwargs in _every_option(Path("x")):
        covered.add(build.__name__)
        assert set(kwargs) == set(inspect.signature(build).parameters), build.__name__
        argv = build(**kwargs)
        args = _parse(argv)
        for name, value in kwargs.items():
            if build is commands.fit and name == "extractor":  # picks the command
                assert argv[0] == f"experiments.fit_{value}"
                continue
            assert _same(_stored(args, name), value), (argv, name, value)
    assert covered == set(commands.__all__)  # a new function is added to the table above
    with pytest.raises(ValueError, match="'naturecnn' is not fitted"):
        commands.fit(extractor="naturecnn", data=Path("d"), out=Path("o"))


@pytest.mark.parametrize("scale", study.SCALES)
def test_every_step_of_every_scale_parses_and_planning_reads_no_results(
    scale, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    asked: list[tuple[str, str]] = []

    def best_run(runs, task, extractor, seeds):
        asked.append((task, extractor))
        return runs / f"{task}_{extractor}_best"

    def no_files(*args, **kwargs):
        raise AssertionError("planning touched a file")

    monkeypatch.setattr(study, "_best_run", best_run)
    with monkeypatch.context() as planning:  # no stat, listing or open while planning
        for name in ("stat", "iterdir", "open", "glob", "rglob"):
            planning.setattr(Path, name, no_files)
        planning.setattr(os, "scandir", no_files)
        steps = study.plan(study.SCALES[scale], collect_workers=2)
    assert asked == []  # the best agent is found when its analysis starts
    for step in steps:
        _parse(step.module_args())
    analysed = any(EXTRACTORS[e].analyze_agent for e in study.SCALES[scale].extractors)
    assert bool(asked) == analysed  # the callables were resolved and parsed too


def test_the_rates_name_their_machine_and_the_dry_run_names_both(capsys, tmp_path, monkeypatch):
    measured = json.loads(resources.files("experiments.study").joinpath("rates.json").read_text())
    assert {"machine", "cpu", "measured", "command", "rates"} <= set(measured)
    assert study.RATES == measured["rates"] and all(r > 0 for r in study.RATES.values())
    assert set(measured["notes"]) <= set(study.RATES)  # notes only of rates it has
    assert Path(study.__file__).parent.joinpath("rates.json").is_file()  # RATES_FILE's name
    monkeypatch.chdir(tmp_path)
    reproduce.main(["--scale", "smoke", "--dry-run"])
    header = capsys.readouterr().out.splitlines()[1]
    assert header.endswith(
        f"estimates from experiments/study/rates.json (measured on {measured['machine']}, "
        f"{measured['measured']}):"
    )
