"""Fit the PCA baseline (32 whitened components of whole frames) and save it.

python -m experiments.fit_pca --data data/starmaze_train.npz --out models/starmaze_pca.pt
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

from agents import ImagePCA
from envs.dataset import read_dataset
from experiments.cli.interrupts import run_command
from experiments.cli.options import output_file, positive_int, resolve_device, torch_device
from experiments.runs.files import writing

__all__ = ["main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.fit_pca",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--data", required=True, help="npz written by envs.collect")
    parser.add_argument(
        "--out", required=True, type=output_file, help="where to save the fitted model (.pt)"
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    parser.add_argument(
        "--frames", type=positive_int, default=None, help="use only the first N frames"
    )
    parser.add_argument("--components", type=positive_int, default=32, help="number of components")
    parser.add_argument(
        "--device", type=torch_device, default="auto", help="torch device (auto: CUDA if available)"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    if Path(args.out).resolve() == Path(args.data).resolve():
        parser.error(f"--out {args.out} is the data file: write the model elsewhere")
    if Path(args.out).exists() and not args.overwrite:  # before the data is read
        parser.error(f"{args.out} exists: pass --overwrite to replace it")
    try:
        walk = read_dataset(args.data, args.frames, fields=("observations",))
        device = resolve_device(args.device)
        model = ImagePCA(walk.input_shape, args.components).to(device)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    frames = walk.observations
    with writing(Path(args.out), parser, replace=args.overwrite):  # one fit at a time
        start = time.perf_counter()
        model.fit(frames)
        seconds = time.perf_counter() - start
        model.cpu().save(args.out)  # atomic
    explained = float(model.pca.explained_variance_ratio.sum())
    print(
        f"fitted PCA on {len(frames)} frames in {seconds:.0f} s ({device}); {args.components} "
        f"components explain {explained:.1%} of the variance; saved {args.out}"
    )


if __name__ == "__main__":
    run_command(main, "python -m experiments.fit_pca")
