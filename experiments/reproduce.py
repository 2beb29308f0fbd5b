"""The whole study by one command: data, fits, representation analysis, PPO runs, report.

    python -m experiments.reproduce --scale medium --dry-run       # the plan and its time
    python -m experiments.reproduce --scale medium                 # run it on this machine
    python -m experiments.reproduce --scale paper --address HEAD:6379   # on a Ray cluster

Runs the study's steps (:mod:`experiments.study.plan`) as a graph of Ray tasks: data -> fits ->
analyses, fits -> PPO training -> evaluation -> report. Each task declares the CPUs it keeps
busy, its torch threads, and a GPU where the cluster has one and the step gains from it.
Without ``--address`` a local Ray uses this machine's cores; ``--address`` joins a running
cluster (the nodes need the project installed and the study's folders on a shared file
system; see :mod:`experiments.study.executor`).

A step whose output exists is skipped, training resumes from its checkpoint, and a failed
step (its log and the command to rerun it are printed) stops only the steps that need it, so
rerunning the study continues where it stopped; ``--only GLOB`` runs part of it (the
matching steps and what they need). Scales:

    smoke    1,000 frames, 512 PPO steps, StarMazeArm, 1 seed     (minutes; measures nothing)
    small    20,000 frames, 15,000 steps, all four tasks, 2 seeds
    medium   the paper's 80,000 frames, 300,000 steps, StarMazeArm and StarMazeRandom, 3 seeds
    online   no dataset: hSFA online and NatureCNN + slowness beside hSFA and NatureCNN,
             300,000 steps, StarMazeArm, 2 seeds (shares medium's runs)
    paper-fast  80,000 frames, 1M (StarMazeArm) / 2M steps, all four tasks, hSFA and PCA,
             3 seeds (about two days here); --extractors naturecnn,customcnn --address HEAD
             fills the CNN cells on a cluster
    paper    80,000 frames, 1M (StarMazeArm) / 2M steps, all four tasks, 5 seeds: days on a CPU

smoke and small keep their data, models, runs and report under ``smoke/`` and ``small/``
subfolders; medium and paper share ``data/`` and ``models/`` (``make starmaze`` uses them
too) and write their table into docs/results.md. Time estimates come from rates measured on
the project machine (2 cores, no GPU): experiments/study/rates.json, which ``--dry-run`` names.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from experiments.cli.interrupts import run_command
from experiments.cli.options import output_folder, positive_int
from experiments.registry import EXTRACTORS
from experiments.runs.files import Claim, ClaimedError
from experiments.study.executor import (
    ClusterUnreachableError,
    StepResult,
    StudyLog,
    check_address,
    execute,
)
from experiments.study.plan import SCALES, describe, plan, select

__all__ = ["build_parser", "main"]


def _extractor_list(text: str) -> tuple[str, ...]:
    """argparse ``type``: "hsfa,pca" -> ("hsfa", "pca"), each a known extractor."""
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    unknown = [name for name in names if name not in EXTRACTORS]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"unknown extractor(s) {', '.join(unknown) or repr(text)}; choose from "
            f"{', '.join(EXTRACTORS)}"
        )
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise argparse.ArgumentTypeError(f"{', '.join(repeated)} named twice; name each once")
    return names


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.reproduce",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--scale", choices=SCALES, default="small", help="the study's size")
    parser.add_argument("--dry-run", action="store_true", help="print the plan and stop")
    parser.add_argument(
        "--cores",
        type=positive_int,
        action="append",
        help="also print the expected time on N cores (repeatable)",
    )
    parser.add_argument(
        "--only",
        action="append",
        metavar="GLOB",
        help="run only the steps whose key matches (repeatable; e.g. 'evaluate/StarMazeArm/*'), "
        "with the steps they need; --dry-run shows the keys",
    )
    parser.add_argument(
        "--address",
        default=None,
        help="a running Ray cluster, HOST:PORT or 'auto' (default: a local Ray on this machine)",
    )
    parser.add_argument(
        "--cpus",
        type=positive_int,
        default=None,
        help="CPUs of the local Ray (default: this machine's cores; more than that runs more "
        "steps at once on shared cores)",
    )
    parser.add_argument(
        "--extractors",
        type=_extractor_list,
        default=None,
        help="comma-separated agents to train instead of the scale's (e.g. naturecnn,customcnn "
        "to fill a paper-fast study's CNN cells on a cluster)",
    )
    parser.add_argument(
        "--collect-workers", type=int, default=1, help="processes per data collection"
    )
    parser.add_argument(
        "--logs",
        type=output_folder,
        default=None,
        help="folder of the steps' logs (default logs/SCALE)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> list[StepResult]:
    """Run the study; returns how each step that was to run ended."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not 1 <= args.collect_workers <= (os.cpu_count() or 1) * 4:
        parser.error(
            f"--collect-workers must be between 1 and {(os.cpu_count() or 1) * 4} (four per "
            f"core of this machine), got {args.collect_workers}"
        )
    if args.cpus is not None and args.address is not None:
        parser.error("--cpus sizes the local Ray; a cluster (--address) has its own CPUs")
    scale = SCALES[args.scale]
    if args.extractors is not None:
        scale = dataclasses.replace(scale, extractors=args.extractors)
    steps = whole = plan(scale, collect_workers=args.collect_workers)
    if args.only:
        try:
            steps = select(steps, args.only)
        except ValueError as err:
            parser.error(str(err))
    here = args.cpus or os.cpu_count() or 1
    cores = [*([] if args.address else [here]), *(args.cores or [])]
    print(describe(scale, steps, cores=cores or [here]), flush=True)
    if args.dry_run:
        return []
    try:
        if args.address is not None:
            check_address(args.address)
        # the data folder too: scales with the paper's frames share it
        runs, data = scale.runs, scale.path("data", "")
        with (
            Claim(runs / ".study.lock", f"{runs} (a study)") as lock,
            Claim(data / ".study.lock", f"{data} (a study)"),
        ):
            if lock.took_over:
                print(f"taking over the claim of a study that ended: {lock.took_over}")
            results = execute(
                steps,
                address=args.address,
                cpus=args.cpus,
                log_dir=args.logs or Path("logs") / scale.name,
                record=StudyLog(
                    scale.runs / f"study-{scale.name}.json",  # scales may share a folder
                    scale=scale.name,
                    reduced=scale.reduced,
                ),
            )
    except (ClusterUnreachableError, ClaimedError) as err:
        parser.error(str(err))
    except KeyboardInterrupt as stop:
        signum = getattr(stop, "signum", signal.SIGINT)
        name = "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name
        print(
            f"study stopped ({name}): its steps were stopped too; rerun the same "
            "command to continue (finished steps are kept, training resumes from its "
            "checkpoint)",
            file=sys.stderr,
        )
        sys.exit(128 + signum)  # 130 for Ctrl-C, 143 for SIGTERM, as the other commands
    failed = [r for r in results if not r.ok]
    if failed:
        lines = [f"  {r.key}: {r.status} ({r.log})" for r in failed]
        sys.exit(
            f"{len(failed)} of {len(results)} steps did not finish:\n"
            + "\n".join(lines)
            + "\nrerun the same command to continue: finished steps are skipped, training "
            "resumes from its checkpoint"
        )
    if any(step.key == "report" for step in steps):
        print(f"study done; results: {scale.report}")
    else:  # --only left the report out
        report = next(step for step in whole if step.key == "report")
        print(
            f"steps done; --only left the report out: once every step it reads has run "
            f"(python -m experiments.reproduce --scale {scale.name} without --only), update "
            f"{scale.report} with python -m {shlex.join(report.args)}"
        )
    return results


if __name__ == "__main__":
    run_command(main, "python -m experiments.reproduce")
