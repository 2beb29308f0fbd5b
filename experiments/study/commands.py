"""The command lines of the study's steps, built from typed arguments.

    commands.train(env=task.env_id, extractor="hsfa", steps=300_000, seed=0, run_dir=run)
    # -> ["experiments.train", "--env", ..., "--run-dir", "runs/..."]: the arguments after
    #    ``python -m``, which :mod:`experiments.study.plan` plans and
    #    :mod:`experiments.study.executor` runs

One function per command the study runs, named after it and taking, keyword-only, the options
the study passes (and a few obvious ones), each named as the command's parser stores it
(``run_dir`` for ``--run-dir``; ``progress=False`` for ``--no-progress``).

They live here rather than beside each command's ``build_parser`` because those modules
import torch, Stable-Baselines3 or Miniworld at their top, and the study must plan (``python
-m experiments.reproduce --dry-run``, the executor on a cluster's head) without them: this
module imports nothing heavy. What keeps the two in step is a test (tests/test_commands.py):
every function, with every option set, is parsed by its command's real ``build_parser()``,
and every step of every scale's plan too, so a flag renamed on either side fails it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from experiments.registry import FITTED

__all__ = ["analyze", "collect", "evaluate", "fit", "report", "train"]


def _flag(name: str, on: bool) -> list[str]:
    return [name] if on else []


def _option(name: str, value: object | None) -> list[str]:
    return [] if value is None else [name, str(value)]


def _joined(name: str, values: Sequence[object] | None) -> list[str]:
    return [] if values is None else [name, ",".join(map(str, values))]


def collect(
    *,
    env: str,
    steps: int,
    seed: int,
    out: Path,
    workers: int = 1,
    overwrite: bool = False,
    progress: bool = True,
) -> list[str]:
    """``envs.collect``: a random walk of ``steps`` frames of ``env`` into ``out`` (.npz)."""
    return [
        "envs.collect",
        *("--env", env, "--steps", str(steps), "--seed", str(seed), "--out", str(out)),
        *("--workers", str(workers)),
        *_flag("--overwrite", overwrite),
        *_flag("--no-progress", not progress),
    ]


def fit(
    *,
    extractor: str,
    data: Path,
    out: Path,
    frames: int | None = None,
    overwrite: bool = False,
) -> list[str]:
    """``experiments.fit_hsfa`` or ``experiments.fit_pca`` (``extractor``'s): fit it on the
    random walk ``data`` and save it to ``out``."""
    if extractor not in FITTED:
        raise ValueError(f"{extractor!r} is not fitted; fitted: {', '.join(FITTED)}")
    return [
        f"experiments.fit_{extractor}",
        *("--data", str(data), "--out", str(out)),
        *_option("--frames", frames),
        *_flag("--overwrite", overwrite),
    ]


def analyze(
    *,
    extractor: str,
    model: Path,
    data: Path,
    out: Path,
    per_layer: bool = False,
    frames: int | None = None,
    overwrite: bool = False,
) -> list[str]:
    """``experiments.analyze``: the features of ``model`` on the test set ``data``, into the
    folder ``out`` (``per_layer``: heading read from every layer of an hSFA too)."""
    return [
        "experiments.analyze",
        *("--extractor", extractor, "--model", str(model), "--data", str(data)),
        *("--out", str(out)),
        *_option("--frames", frames),
        *_flag("--overwrite", overwrite),
        *_flag("--per-layer", per_layer),
    ]


def train(
    *,
    env: str,
    extractor: str,
    steps: int,
    seed: int,
    run_dir: Path,
    model: Path | None = None,
    precompute_features: bool = False,
    resume: bool = False,
    progress: bool = True,
) -> list[str]:
    """``experiments.train``: PPO with ``extractor`` on ``env`` for ``steps`` steps into
    ``run_dir`` (``model``: a fitted extractor's file; ``resume``: from its checkpoint)."""
    return [
        "experiments.train",
        *("--env", env, "--extractor", extractor, "--steps", str(steps), "--seed", str(seed)),
        *("--run-dir", str(run_dir)),
        *_flag("--resume", resume),
        *_flag("--no-progress", not progress),
        *_option("--model", model),
        *_flag("--precompute-features", precompute_features),
    ]


def evaluate(
    *,
    target: Path,
    episodes: int,
    seed: int | None = None,
    random: bool = True,
    overwrite: bool = False,
    device: str | None = None,
    progress: bool = True,
) -> list[str]:
    """``experiments.evaluate``: ``episodes`` episodes of the run (or model) ``target``
    (``random=False``: without the random policy's baseline)."""
    return [
        "experiments.evaluate",
        str(target),
        *("--episodes", str(episodes)),
        *_option("--seed", seed),
        *_flag("--no-random", not random),
        *_flag("--overwrite", overwrite),
        *_option("--device", device),
        *_flag("--no-progress", not progress),
    ]


def report(
    *,
    runs: Sequence[Path],
    out: Path,
    analyses: Path | None = None,
    readouts: Path | None = None,
    section: str | None = None,
    extractors: Sequence[str] | None = None,
    tasks: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    min_steps: int | None = None,
    paper_steps: bool = False,
    paper_rows: Sequence[str] | None = None,
) -> list[str]:
    """``experiments.report``: the results table of the runs under ``runs`` (and the
    representations of ``analyses``, or beside the table the read-outs of ``readouts``)
    into the marked ``section`` of ``out``."""
    return [
        "experiments.report",
        *map(str, runs),
        *("--out", str(out)),
        *_option("--analyses", analyses),
        *_option("--readouts", readouts),
        *_option("--section", section),
        *_joined("--extractors", extractors),
        *_joined("--tasks", tasks),
        *_joined("--seeds", seeds),
        *_option("--min-steps", min_steps),
        *(["--paper-steps"] if paper_steps else []),
        *_joined("--paper-rows", paper_rows),
    ]
