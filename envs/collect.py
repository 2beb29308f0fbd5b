"""Collect a random-walk data set for hSFA / PCA into a compressed .npz (:mod:`envs.walk`).

Command line::

    python -m envs.collect --env MiniWorld-StarMaze-v0 --steps 80000 --seed 0 \\
        --out data/starmaze_train.npz [--workers N] [--overwrite]

The file format is :mod:`envs.dataset`'s. With ``--workers N`` the steps are split into N
consecutive blocks, each collected by its own process with its own episodes and seed
``seed + i``; block ``i`` starts a new episode at its first row.
"""

from __future__ import annotations

import argparse
import errno
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from envs.dataset import metadata, write_dataset
from envs.headless import OpenGLUnavailableError
from envs.walk import claim_output, collect, remove_stale_scratch, scratch_prefix


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _stopped(message: str, err: KeyboardInterrupt) -> None:
    """One line on stderr, then exit 130 after Ctrl-C and 143 after SIGTERM."""
    name = str(err) or "SIGINT"
    print(message.format(signal=name), file=sys.stderr)
    sys.exit({"SIGTERM": 143, "SIGHUP": 129}.get(name, 130))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m envs.collect",
        description="Collect a random-walk data set (observations, positions, headings, "
        "actions, episode starts) into a compressed .npz.",
    )
    parser.add_argument("--env", default="MiniWorld-StarMaze-v0", help="gymnasium id")
    parser.add_argument("--steps", type=int, default=80_000, help="rows to collect")
    parser.add_argument("--seed", type=int, default=0, help="worker i uses seed + i")
    parser.add_argument("--out", type=Path, required=True, help="output file, *.npz")
    parser.add_argument("--workers", type=int, default=1, help="processes to split steps over")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    parser.add_argument(
        "--compress-level",
        type=int,
        default=1,
        choices=range(10),
        metavar="0-9",
        help="zlib level of the .npz (default 1: fast; 6 is np.savez_compressed's)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


def _parse_args(argv: list[str] | None) -> tuple[argparse.ArgumentParser, argparse.Namespace]:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.out.suffix != ".npz":
        parser.error(f"--out must end in .npz, got {args.out}")
    if args.out.is_dir():
        parser.error(f"--out {args.out} is a folder; name a file in it")
    for folder in args.out.absolute().parents:  # the nearest existing folder must take files
        if folder.exists():
            if not folder.is_dir():
                parser.error(f"--out {args.out}: {folder} is a file, not a folder")
            try:
                tempfile.TemporaryFile(dir=folder).close()
            except OSError as err:
                parser.error(f"--out {args.out}: cannot create files in {folder} ({err.strerror})")
            break
    if args.out.exists() and not args.overwrite:
        parser.error(f"{args.out} exists; pass --overwrite to replace it")
    if args.out.is_file():
        try:  # an immutable file cannot be replaced, though its folder is writable
            open(args.out, "ab").close()
        except OSError as err:
            parser.error(f"{args.out} cannot be replaced ({err.strerror}); choose another --out")
    if args.steps < 1:
        parser.error(f"--steps must be positive, got {args.steps}")
    if not 0 <= args.seed < 2**32:
        parser.error(f"--seed must be in 0 .. 2**32 - 1, got {args.seed}")
    if not 1 <= args.workers <= args.steps:
        parser.error(f"--workers must be between 1 and --steps, got {args.workers}")
    return parser, args


def main(argv: list[str] | None = None) -> None:
    try:
        _main(argv)
    except KeyboardInterrupt as err:  # before the collection's own handling (e.g. GL start-up)
        _stopped("collection stopped ({signal}): nothing was written", err)
    except OpenGLUnavailableError as err:
        sys.exit(f"python -m envs.collect: {err}")


def _main(argv: list[str] | None) -> None:
    parser, args = _parse_args(argv)
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        claim = claim_output(args.out)  # a second collection into --out is refused at once
    except OSError as err:  # FileExistsError: another collection; others: cannot write there
        parser.error(
            str(err) if isinstance(err, FileExistsError) else f"cannot write {args.out}: {err}"
        )
    if args.out.exists() and not args.overwrite:  # finished by a collection that just ended
        parser.error(f"{args.out} exists; pass --overwrite to replace it")
    for folder in remove_stale_scratch(args.out):
        print(f"removed {folder}, left by a collection that was killed")
    for signum in (signal.SIGTERM, signal.SIGHUP):  # clean up as after Ctrl-C
        signal.signal(signum, _raise_interrupt)
    began = time.perf_counter()
    try:
        arrays, timings = collect(
            args.env,
            args.steps,
            seed=args.seed,
            workers=args.workers,
            scratch_dir=args.out.parent,
            progress=not args.no_progress,
            scratch_prefix=scratch_prefix(args.out),
        )
    except ValueError as err:
        parser.error(str(err))
    except KeyboardInterrupt as err:
        _stopped(f"collection stopped ({{signal}}): {args.out} was not written", err)
    collected = time.perf_counter() - began
    arrays |= metadata(args.env, args.seed)
    try:
        write_dataset(args.out, arrays, overwrite=args.overwrite, compresslevel=args.compress_level)
    except KeyboardInterrupt as err:  # write_dataset removed its temporary file
        _stopped(f"collection stopped while writing ({{signal}}): {args.out} was not written", err)
    except OSError as err:
        raw = sum(a.nbytes for a in arrays.values()) / 2**20
        full = err.errno in (errno.ENOSPC, errno.EDQUOT)
        parser.error(
            f"the disk of {args.out.parent} is full: the {args.steps:,} steps need up to "
            f"{raw:,.0f} MiB (less once compressed); free space or write elsewhere, nothing "
            "was written"
            if full
            else f"cannot write {args.out}: {err}"
        )
    total = time.perf_counter() - began
    episodes = int(arrays["episode_starts"].sum())
    per_worker = np.mean([t.steps_per_s for t in timings])
    per_cpu = np.mean([t.steps_per_cpu_s for t in timings])
    print(
        f"{args.steps} steps ({episodes} episodes) of {args.env}, {args.workers} worker(s): "
        f"{per_worker:.0f} steps/s per worker ({per_cpu:.0f} per CPU-second), "
        f"{args.steps / collected:.0f} steps/s overall with start-up"
    )
    size = args.out.stat().st_size / 2**20
    print(f"wrote {args.out} ({size:.1f} MiB) in {total - collected:.1f} s")
    claim.truncate(0)  # the (hidden) file stays: removing it would race with a new claim
    claim.close()


if __name__ == "__main__":
    main()
