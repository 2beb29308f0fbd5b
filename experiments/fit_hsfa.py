"""Fit the paper's hSFA on collected frames and save it.

python -m experiments.fit_hsfa --data data/starmaze_train.npz --out models/starmaze_hsfa.pt
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from stable_baselines3.common.utils import get_device

from torch_sfa import HSFA

__all__ = ["load_frames", "main"]


def load_frames(path: str | Path, max_frames: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The ``observations`` (T, H, W, C) uint8 and ``episode_starts`` (T,) of a collect npz."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"no frames at {path}: collect them with "
            f"python -m envs.collect --env MiniWorld-StarMaze-v0 --steps 80000 --out {path}"
        )
    with np.load(path) as data:
        missing = {"observations", "episode_starts"} - set(data.files)
        if missing:
            raise ValueError(f"{path} lacks {sorted(missing)}; it is not an envs.collect file")
        frames, starts = data["observations"], data["episode_starts"]
    if max_frames is not None:
        frames, starts = frames[:max_frames], starts[:max_frames]
    if frames.ndim != 4 or frames.dtype != np.uint8:
        raise ValueError(
            f"{path}: expected (T, H, W, C) uint8 frames, got {frames.shape} {frames.dtype}"
        )
    return frames, starts


def input_shape_of(frames: np.ndarray) -> tuple[int, int, int]:
    """(C, H, W) of channels-last (T, H, W, C) frames."""
    _, h, w, c = frames.shape
    return c, h, w


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--data", required=True, help="npz written by envs.collect")
    parser.add_argument("--out", required=True, help="where to save the fitted model (.pt)")
    parser.add_argument("--frames", type=int, default=None, help="use only the first N frames")
    parser.add_argument("--batch-size", type=int, default=256, help="frames per fitting chunk")
    parser.add_argument("--seed", type=int, default=0, help="seed of the fitting noise")
    parser.add_argument("--device", default="auto", help="torch device (auto: CUDA if available)")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    frames, starts = load_frames(args.data, args.frames)
    device = get_device(args.device)
    model = HSFA.paper(input_shape=input_shape_of(frames)).to(device)
    start = time.perf_counter()
    model.fit(frames, starts, batch_size=args.batch_size, seed=args.seed)
    seconds = time.perf_counter() - start
    model.cpu().save(args.out)  # atomic
    deltas = model.delta_values
    print(
        f"fitted hSFA on {len(frames)} frames in {seconds:.0f} s ({device}); "
        f"delta values {deltas[0]:.4f} .. {deltas[-1]:.4f}; saved {args.out}"
    )


if __name__ == "__main__":
    main()
