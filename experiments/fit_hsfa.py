"""Fit the paper's hSFA on collected frames and save it.

    python -m experiments.fit_hsfa --data data/starmaze_train.npz --out models/starmaze_hsfa.pt

``--turn-weight W`` adds the learning-rate adaptation the paper's appendix suggests for fast
rotations (the data must record ``actions``): the frames a turn reached get weight W, the
others 1, and a temporal difference the geometric mean of its two frames' weights, so that
changes of heading count as slower. Per-frame weights only approximate per-difference ones: a
lone turn gets sqrt(W), as does the forward step after it.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

from stable_baselines3.common.utils import get_device

from envs.dataset import read_dataset, valid_turn_weight
from experiments.options import non_negative_int, output_file, positive_int, torch_device
from experiments.runs import writing
from torch_sfa import HSFA

__all__ = ["main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.fit_hsfa",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--data", required=True, help="npz written by envs.collect")
    parser.add_argument(
        "--out", required=True, type=output_file, help="where to save the fitted model (.pt)"
    )
    parser.add_argument(
        "--frames", type=positive_int, default=None, help="use only the first N frames"
    )
    parser.add_argument(
        "--batch-size", type=positive_int, default=256, help="frames per fitting chunk"
    )
    parser.add_argument(
        "--seed", type=non_negative_int, default=0, help="seed of the fitting noise"
    )
    parser.add_argument(
        "--turn-weight",
        type=float,
        default=None,
        help="weight of the frames a turn reached (learning-rate adaptation; needs recorded "
        "actions; default: none, the paper's fit)",
    )
    parser.add_argument(
        "--device", type=torch_device, default="auto", help="torch device (auto: CUDA if available)"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    if Path(args.out).resolve() == Path(args.data).resolve():
        parser.error(f"--out {args.out} is the data file: write the model elsewhere")
    if args.turn_weight is not None and not valid_turn_weight(args.turn_weight):
        parser.error(f"--turn-weight must be a positive number, got {args.turn_weight}")
    try:
        walk = read_dataset(args.data, args.frames, fields=("observations", "episode_starts"))
        weights = None if args.turn_weight is None else walk.turn_weights(args.turn_weight)
        model = HSFA.paper(input_shape=walk.input_shape)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    frames, starts = walk.observations, walk.episode_starts
    device = get_device(args.device)
    model = model.to(device)
    with writing(Path(args.out), parser):  # a second fit to --out is refused
        start = time.perf_counter()
        model.fit(frames, starts, weights, batch_size=args.batch_size, seed=args.seed)
        seconds = time.perf_counter() - start
        model.cpu().save(args.out)  # atomic
    deltas = model.delta_values
    weighted = "" if weights is None else f", turn weight {args.turn_weight:g} (weighted deltas)"
    print(
        f"fitted hSFA on {len(frames)} frames in {seconds:.0f} s ({device}{weighted}); "
        f"delta values {deltas[0]:.4f} .. {deltas[-1]:.4f}; saved {args.out}"
    )
    for sfa, n in model.dropped_directions.items():
        print(f"  {sfa}: dropped {n} input directions below the statistics' precision")


if __name__ == "__main__":
    main()
