"""How the heading and position read-outs of hSFA depend on how it was fitted.

    python -m experiments.hsfa_variants --train data/starmaze_train.npz \\
        --test data/starmaze_test.npz --frames 40000 80000 --noise-std 0.01 0.05 \\
        --episodes marked ignored --out reports/starmaze_variants.json

Fits the paper's hSFA network once for every combination of the listed settings and scores each
on the test set as ``experiments.analyze`` does (regressions fitted on the first half of the
test set, scored on the second):

- ``--frames``: training frames used (the first N of ``--train``);
- ``--noise-std``: the noise that regularises each layer's SFA (the paper's network: 0.01);
- ``--episodes``: ``marked`` takes no temporal difference across an episode reset (the default
  of ``experiments.fit_hsfa``), ``ignored`` fits as if the random walk never restarted;
- ``--components``: output features of the top layer, all of which the read-outs use (the
  paper: 32);
- ``--turn-weight``: learning-rate adaptation for fast rotations, the weight of the frames a
  turn reached (``experiments.fit_hsfa --turn-weight``; 1: none, the paper's fit).

``--finetune`` fits each variant on the first 90 % of its frames instead and then fine-tunes
it end to end (``HSFA.finetune`` with its defaults; the last 10 % are its held-out part, or
more where 10 % is too few frames to score: 17 % of 5,000), and
scores it both ways: the row's ``closed_form`` and ``finetuned`` read-outs, with the time the
fine-tuning took and the machine. ``experiments.report --variants`` tables such rows:

    python -m experiments.hsfa_variants --train data/wallgap_train.npz \
        --test data/wallgap_test.npz --frames 5000 10000 20000 --finetune --threads 1 \
        --out reports/finetune_sizes/wallgap.json

Results are appended to ``--out`` (JSON) as each variant finishes; variants already there are
skipped, so the command resumes.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from envs.dataset import read_dataset, valid_turn_weight
from experiments.analysis.decoding import (
    KNN_NEIGHBORS,
    decode_position,
    feature_slowness,
    fewest_frames,
    reconstruct_heading,
)
from experiments.analysis.features import compute_features
from experiments.cli.interrupts import run_command
from experiments.cli.machine import cpu_model
from experiments.cli.options import (
    non_negative_float,
    non_negative_int,
    output_file,
    positive_float,
    positive_int,
    random_seed,
)
from torch_sfa import HSFA, PAPER_FEATURES, delta_values
from torch_sfa.finetune import HELD_OUT, check_split, held_out_start
from torch_sfa.io import atomic_path

__all__ = ["fit_variant", "main", "score"]


def fit_variant(
    frames: np.ndarray,
    starts: np.ndarray | None,
    noise_std: float,
    components: int = PAPER_FEATURES,
    seed: int = 0,
    sample_weights: np.ndarray | None = None,
) -> HSFA:
    """The paper's hSFA network with another noise level and number of output features,
    fitted on (T, H, W, C) frames (with optional per-frame weights, see ``HSFA.fit``)."""
    _, h, w, c = frames.shape
    paper = HSFA.paper(input_shape=(c, h, w), n_components=components)
    model = HSFA(paper.input_shape, paper.layer_configs, noise_std=noise_std, clip=paper.clip)
    return model.fit(frames, starts, sample_weights, seed=seed).eval()


def score(
    features: np.ndarray, test_set: Any, knn_neighbors: int = KNN_NEIGHBORS
) -> dict[str, float]:
    """The analysis read-outs of (T, F) test-set features, as plain numbers."""
    heading = reconstruct_heading(features, test_set.headings)
    heading_knn = reconstruct_heading(features, test_set.headings, k=knn_neighbors)
    position = decode_position(features, test_set.positions, k=knn_neighbors)
    deltas = delta_values(torch.from_numpy(features), torch.from_numpy(test_set.episode_starts))
    _, _, whitened = feature_slowness(features, test_set.episode_starts)
    if position.r2_linear < -1:  # worse than guessing the mean by far
        print(
            f"warning: the linear position read-out gives R^2 {position.r2_linear:.3g} on the "
            "evaluation half: the features there lie far outside the fitting half's range "
            "(a fit on few frames extrapolates); more training or test frames help",
            file=sys.stderr,
        )
    return {
        "heading_mean_error_deg": heading.mean_error_deg,
        "heading_median_error_deg": heading.median_error_deg,
        "heading_knn_mean_error_deg": heading_knn.mean_error_deg,
        "position_r2_linear": position.r2_linear,
        "position_r2_knn": position.r2_knn,
        "position_mean_error_knn": position.mean_error_knn,
        "test_delta_median": float(deltas.median()),
        "test_whitened_slowness": whitened,
    }


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.hsfa_variants",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--train", required=True, type=Path, help="training set (envs.collect)")
    parser.add_argument("--test", required=True, type=Path, help="test set (envs.collect)")
    parser.add_argument("--out", required=True, type=output_file, help="results file (.json)")
    parser.add_argument(
        "--frames", type=positive_int, nargs="+", default=[None], help="training frames"
    )
    parser.add_argument("--noise-std", type=non_negative_float, nargs="+", default=[0.01])
    parser.add_argument("--episodes", nargs="+", choices=("marked", "ignored"), default=["marked"])
    parser.add_argument("--components", type=positive_int, nargs="+", default=[PAPER_FEATURES])
    parser.add_argument(
        "--turn-weight",
        type=float,
        nargs="+",
        default=[1.0],
        help="weights of the frames a turn reached (1: none; needs recorded actions)",
    )
    parser.add_argument(
        "--test-frames", type=positive_int, default=None, help="first N test frames"
    )
    parser.add_argument(
        "--finetune",
        action="store_true",
        help="fit on the first 90 %% of the frames, fine-tune (HSFA.finetune), score both",
    )
    parser.add_argument(
        "--max-minutes", type=positive_float, default=10.0, help="fine-tuning time at most"
    )
    parser.add_argument("--seed", type=random_seed, default=0)
    parser.add_argument(
        "--threads", type=non_negative_int, default=0, help="torch CPU threads (0: default)"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not all(valid_turn_weight(w) for w in args.turn_weight):
        parser.error(f"--turn-weight values must be positive numbers, got {args.turn_weight}")
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.test.resolve() == args.train.resolve():
        parser.error(
            f"--test {args.test} is the training file: score on frames the fit has not seen "
            "(collect a test set with another --seed)"
        )
    try:
        test_set = read_dataset(args.test, args.test_frames)
        train = read_dataset(args.train)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    least = fewest_frames(max(args.components))
    if len(test_set) < least:
        parser.error(
            f"{args.test} gives {len(test_set)} test frames, too few for the read-outs of "
            f"{max(args.components)} features (fitted on half): pass at least {least}"
        )
    try:
        results = json.loads(args.out.read_text()) if args.out.is_file() else []
    except (OSError, UnicodeDecodeError, ValueError) as err:
        parser.error(
            f"{args.out} is not a results file of this command ({err}); choose another --out"
        )
    if not isinstance(results, list) or not all(isinstance(r, dict) for r in results):
        parser.error(f"{args.out} is not a results file of this command; choose another --out")
    if train.actions is None and any(w != 1.0 for w in args.turn_weight):
        parser.error(
            f"{args.train} records no actions, which --turn-weight needs: collect it again "
            "with python -m envs.collect"
        )
    if args.finetune:  # each size must leave a held-out part, before anything is fitted
        try:
            for frames in args.frames:
                held_out_share(HSFA.paper(input_shape=train.input_shape), frames or len(train))
        except ValueError as err:
            parser.error(f"--frames {frames}: {err}")
    grid = itertools.product(
        args.frames, args.noise_std, args.episodes, args.components, args.turn_weight
    )
    for frames, noise, episodes, components, turn_weight in grid:
        n = len(train) if frames is None else min(frames, len(train))
        variant = {
            "train": str(args.train),
            "frames": n,
            "noise_std": noise,
            "episodes": episodes,
            "components": components,
            "turn_weight": turn_weight,
            "finetune": args.finetune,
        }
        defaults = {
            "components": PAPER_FEATURES,
            "turn_weight": 1.0,
            "finetune": False,
        }  # results written before the option
        if any({k: {**defaults, **r}.get(k) for k in variant} == variant for r in results):
            print(f"done already: {variant}")
            continue
        print(f"fitting {variant}", flush=True)
        try:
            row = {**variant, **_fit_and_score(args, train, test_set, variant)}
        except ValueError as err:
            parser.error(f"{variant}: {err}")
        results.append(row)
        with atomic_path(args.out) as tmp:
            tmp.write_text(json.dumps(results, indent=2) + "\n")
        print(_result_line(row), flush=True)
    return results


def held_out_share(model: HSFA, n_frames: int) -> float:
    """The share of ``n_frames`` that fine-tuning holds out: ``HSFA.finetune``'s 10 %, or the
    least whole percentage that leaves enough frames to score ``model`` on; ValueError when
    no split of ``n_frames`` has enough on both sides."""
    need = max(model.min_frames(), 4 * model.out_features)
    share = max(HELD_OUT, math.ceil(100 * need / n_frames) / 100)
    check_split(model, n_frames, min(share, 0.5))
    return share


def _fit_and_score(
    args: argparse.Namespace, train: Any, test_set: Any, variant: dict[str, Any]
) -> dict[str, Any]:
    """A results row's measurements: the variant fitted (and with ``--finetune`` fine-tuned)
    on the first ``variant["frames"]`` training frames, scored on the test set."""
    n = variant["frames"]
    held_out = held_out_share(HSFA.paper(input_shape=train.input_shape), n) if args.finetune else 0
    cut = held_out_start(n, held_out) if args.finetune else n
    starts = train.episode_starts[:n] if variant["episodes"] == "marked" else None
    weights = None
    if variant["turn_weight"] != 1.0:
        weights = train.turn_weights(variant["turn_weight"])[:cut]
    began = time.perf_counter()
    model = fit_variant(
        train.observations[:cut],
        None if starts is None else starts[:cut],
        variant["noise_std"],
        variant["components"],
        args.seed,
        weights,
    )
    row: dict[str, Any] = {"test": str(args.test), "test_frames": len(test_set)}
    row["fit_seconds"] = round(time.perf_counter() - began, 1)
    row.update(
        score(compute_features(model, test_set.observations, desc="test features"), test_set)
    )
    if not args.finetune:
        return row
    where = {key: row.pop(key) for key in ("test", "test_frames", "fit_seconds")}
    row = {**where, "closed_form": row, "machine": cpu_model(), "threads": torch.get_num_threads()}
    row["held_out"] = held_out
    model.finetune(
        train.observations[:n],
        starts,
        held_out=held_out,
        max_seconds=60 * args.max_minutes,
        seed=args.seed,
        progress=False,
    )
    result = model.finetune_result
    features = compute_features(model, test_set.observations, desc="test features")
    row["finetuned"] = score(features, test_set)
    row["finetune_seconds"] = round(result.seconds, 1)
    row["finetune_result"] = {
        "steps": result.steps,
        "stopped": result.stopped,
        "summary": result.summary(),
    }
    return row


def _result_line(row: dict[str, Any]) -> str:
    """What a finished variant printed: its read-outs (closed-form and fine-tuned)."""
    scores = [("", row)] if "closed_form" not in row else [
        ("closed form: ", row["closed_form"]), ("fine-tuned: ", row["finetuned"])
    ]  # fmt: skip
    lines = [
        f"  {label}heading {r['heading_mean_error_deg']:.1f} deg mean "
        f"({r['heading_median_error_deg']:.1f} median, kNN {r['heading_knn_mean_error_deg']:.1f});"
        f" position R^2 linear {r['position_r2_linear']:.3f}, kNN {r['position_r2_knn']:.3f}; "
        f"whitened slowness {r.get('test_whitened_slowness') or float('nan'):.4f}"
        for label, r in scores
    ]
    if "finetune_result" in row:
        lines.append(f"  {row['finetune_result']['summary']}")
    return "\n".join(lines)


if __name__ == "__main__":
    run_command(main, "python -m experiments.hsfa_variants")
