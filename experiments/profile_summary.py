"""Where a training's time goes: py-spy's samples of the trainer and its workers, by activity.

    py-spy record --pid PID --subprocesses --duration 60 --format raw -o train.txt
    python -m experiments.profile_summary train.txt      # or train.txt.gz

The input is py-spy's collapsed stacks ("frame;frame;... count" per line, every process of
the training). Each sample goes to the first activity below whose frames it contains; the
table gives the share of all samples, which on a machine whose cores are all busy is the share
of its CPU time (py-spy leaves out samples of processes that wait idly).
"""

from __future__ import annotations

import argparse
import gzip
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from experiments.cli.interrupts import run_command

__all__ = ["ACTIVITIES", "activity_shares", "main"]

#: (activity, functions that a sample's stack must all contain), first match wins; an
#: activity may have several entries
ACTIVITIES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("worker: hSFA features, quadratic forms", ("FeatureVecEnv.features", "Expansion.linear")),
    ("worker: hSFA features, layer reductions", ("FeatureVecEnv.features", "_reduced")),
    ("worker: hSFA features, pixels to floats", ("FeatureVecEnv.features", "PixelInput")),
    ("worker: hSFA features, pixels to floats", ("FeatureVecEnv.features", "_check_ready")),
    ("worker: hSFA features, other", ("FeatureVecEnv.features",)),
    ("worker: rendering", ("_serve", "render")),
    ("worker: environment step, other", ("_serve", "step")),
    ("worker: sending results", ("_serve", "send")),
    ("worker: waiting for a command", ("_serve", "recv")),
    ("worker: other", ("_serve",)),
    ("trainer: PPO update", ("PPO.train",)),
    ("trainer: waiting for the workers", ("collect_rollouts", "recv")),
    ("trainer: sending actions", ("collect_rollouts", "send")),
    ("trainer: policy forward", ("collect_rollouts", "forward")),
    ("trainer: rest of the rollout", ("collect_rollouts",)),
)


def activity_shares(lines: Sequence[str]) -> tuple[Counter[str], int]:
    """Samples per activity of :data:`ACTIVITIES` ("other" for the rest) and their total."""
    samples: Counter[str] = Counter()
    for line in lines:
        stack, _, count = line.rstrip().rpartition(" ")
        if not stack or not count.isdigit():
            continue
        # function names only: no "process PID: command line", no "(file.py:line)"
        functions = ";".join(
            frame.split(" (")[0] for frame in stack.split(";") if not frame.startswith("process ")
        )
        name = next(
            (name for name, frames in ACTIVITIES if all(f in functions for f in frames)), "other"
        )
        samples[name] += int(count)
    return samples, sum(samples.values())


def main(argv: Sequence[str] | None = None) -> Counter[str]:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.profile_summary",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("raw", type=Path, help="py-spy record --format raw output")
    args = parser.parse_args(argv)
    try:
        opened = gzip.open if args.raw.suffix == ".gz" else open
        with opened(args.raw, "rt") as raw:
            samples, total = activity_shares(raw.read().splitlines())
    except (OSError, EOFError, UnicodeDecodeError) as err:
        parser.error(f"cannot read {args.raw}: {err}")
    if not total:
        parser.error(f"{args.raw} holds no py-spy samples (record with --format raw)")
    print(f"{total:,} samples\n\n| activity | share of samples |\n| --- | ---: |")
    for name, count in samples.most_common():
        print(f"| {name} | {count / total:.1%} |")
    return samples


if __name__ == "__main__":
    run_command(main, "python -m experiments.profile_summary")
