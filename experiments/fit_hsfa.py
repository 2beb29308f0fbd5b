"""Fit the paper's hSFA on collected frames and save it.

    python -m experiments.fit_hsfa --data data/starmaze_train.npz --out models/starmaze_hsfa.pt

``--turn-weight W`` adds the learning-rate adaptation the paper's appendix suggests for fast
rotations (the data must record ``actions``): the frames a turn reached get weight W, the
others 1, and a temporal difference the geometric mean of its two frames' weights, so that
changes of heading count as slower. Per-frame weights only approximate per-difference ones: a
lone turn gets sqrt(W), as does the forward step after it.

``--finetune`` then trains the fitted network end to end by gradient (``HSFA.finetune``: the
whitened slowness of random transitions, early stopping on the last 10% of the frames, the
outputs whitened again at the end); the closed-form fit then leaves those 10% out.
``--init MODEL`` fine-tunes a saved fit instead of fitting (one that did not see the last 10%
of ``--data``: otherwise early stopping sees no gain):

    python -m experiments.fit_hsfa --data data/starmaze_train.npz \
        --init models/starmaze_hsfa.pt --finetune --out models/starmaze_hsfa_finetuned.pt
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from envs.dataset import read_dataset, valid_turn_weight
from experiments.cli.interrupts import run_command
from experiments.cli.options import (
    held_out_fraction,
    non_negative_int,
    output_file,
    positive_float,
    positive_int,
    random_seed,
    resolve_device,
    torch_device,
)
from experiments.runs.files import writing
from torch_sfa import HSFA
from torch_sfa.finetune import HELD_OUT, check_split, held_out_start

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
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    parser.add_argument(
        "--frames", type=positive_int, default=None, help="use only the first N frames"
    )
    parser.add_argument(
        "--batch-size", type=positive_int, default=256, help="frames per fitting chunk"
    )
    parser.add_argument(
        "--seed", type=random_seed, default=0, help="seed of the fitting noise and sampling"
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
    tune = parser.add_argument_group("fine-tuning by gradient (HSFA.finetune)")
    tune.add_argument("--finetune", action="store_true", help="fine-tune after fitting")
    tune.add_argument(
        "--init", type=Path, default=None, help="start from this fitted model instead of fitting"
    )
    tune.add_argument(
        "--held-out",
        type=held_out_fraction,
        default=HELD_OUT,
        help="last share of the frames that early stopping scores on (default 0.1)",
    )
    tune.add_argument("--lr", type=positive_float, default=3e-4, help="Adam's learning rate")
    tune.add_argument("--max-steps", type=positive_int, default=2000, help="gradient steps at most")
    tune.add_argument(
        "--max-minutes", type=positive_float, default=10.0, help="training time at most"
    )
    tune.add_argument("--threads", type=non_negative_int, default=0, help="torch threads (0: all)")
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    if Path(args.out).resolve() == Path(args.data).resolve():
        parser.error(f"--out {args.out} is the data file: write the model elsewhere")
    if Path(args.out).exists() and not args.overwrite:  # before the data is read
        parser.error(f"{args.out} exists: pass --overwrite to replace it")
    if args.turn_weight is not None and not valid_turn_weight(args.turn_weight):
        parser.error(f"--turn-weight must be a positive number, got {args.turn_weight}")
    if args.init is not None and not args.finetune:
        parser.error("--init starts the fine-tuning from a saved fit: pass --finetune too")
    tuning = [f"--{k.replace('_', '-')}" for k in ("held_out", "lr", "max_steps", "max_minutes")
              if getattr(args, k) != parser.get_default(k)]  # fmt: skip
    if tuning and not args.finetune:
        parser.error(f"{', '.join(tuning)}: options of the fine-tuning, for --finetune only")
    if args.finetune and args.turn_weight is not None:
        parser.error("--turn-weight weights the closed-form fit only; fine-tuning ignores it")
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        walk = read_dataset(args.data, args.frames, fields=("observations", "episode_starts"))
        weights = None if args.turn_weight is None else walk.turn_weights(args.turn_weight)
        if args.init is not None:
            model = HSFA.load(args.init)
            if model.input_shape != walk.input_shape:
                raise ValueError(
                    f"{args.init} takes frames of shape {model.input_shape}, {args.data} holds "
                    f"{walk.input_shape}"
                )
        else:
            try:
                model = HSFA.paper(input_shape=walk.input_shape)
            except ValueError as err:
                c, h, w = walk.input_shape
                raise ValueError(
                    f"{args.data} holds {h} x {w} frames with {c} channels, which the paper's "
                    f"receptive fields do not tile ({err}); collect 60 x 80 RGB frames"
                ) from None
        if args.finetune:
            check_split(model, len(walk.observations), args.held_out)  # before the fit
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    frames, starts = walk.observations, walk.episode_starts
    device = resolve_device(args.device)
    model = model.to(device)
    with writing(Path(args.out), parser, replace=args.overwrite):  # one fit at a time
        if args.init is None:
            # with --finetune the fit leaves out the frames that fine-tuning holds out
            cut = held_out_start(len(frames), args.held_out) if args.finetune else len(frames)
            start = time.perf_counter()
            model.fit(
                frames[:cut],
                starts[:cut],
                None if weights is None else weights[:cut],
                batch_size=args.batch_size,
                seed=args.seed,
            )
            seconds = time.perf_counter() - start
            deltas = model.delta_values
            weighted = "" if weights is None else f", turn weight {args.turn_weight:g}"
            print(
                f"fitted hSFA on {cut} frames in {seconds:.0f} s ({device}{weighted}); "
                f"delta values {deltas[0]:.4f} .. {deltas[-1]:.4f}"
            )
            for sfa, n in model.dropped_directions.items():
                print(f"  {sfa}: dropped {n} input directions below the statistics' precision")
        if args.finetune:
            model.finetune(
                frames,
                starts,
                held_out=args.held_out,
                lr=args.lr,
                max_steps=args.max_steps,
                max_seconds=60 * args.max_minutes,
                seed=args.seed,
            )
            print(model.finetune_result.summary())
        model.cpu().save(args.out)  # atomic
    print(f"saved {args.out}")


if __name__ == "__main__":
    run_command(main, "python -m experiments.fit_hsfa")
