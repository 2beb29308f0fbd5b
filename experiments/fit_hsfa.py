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
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from stable_baselines3.common.utils import get_device

from torch_sfa import HSFA

__all__ = [
    "TARGET_FREE_ENV",
    "TURN_ACTIONS",
    "load_actions",
    "load_frames",
    "main",
    "no_actions_message",
    "turn_weights",
    "warn_if_target_data",
    "valid_turn_weight",
]

#: the turning actions of the envs' action set (0 turn left, 1 turn right, 2 move forward)
TURN_ACTIONS = (0, 1)


#: each task's target-free variant, on whose frames hSFA and PCA are fitted and analysed
#: (written out here because importing ``envs`` opens an OpenGL context)
TARGET_FREE_ENV = {
    "MiniWorld-StarMazeArm-v0": "MiniWorld-StarMaze-v0",
    "MiniWorld-StarMazeRandom-v0": "MiniWorld-StarMaze-v0",
    "MiniWorld-WallGap-v0": "MiniWorld-WallGapEmpty-v0",
    "MiniWorld-FourColoredRooms-v0": "MiniWorld-FourColoredRoomsEmpty-v0",
}


def warn_if_target_data(path: str | Path, data: np.lib.npyio.NpzFile) -> bool:
    """Warn on stderr if ``data`` (an open collect npz) was recorded with the red box placed.

    The paper fits and analyses representations on frames of the target-free variants
    (:data:`TARGET_FREE_ENV`); a box at a new place each episode adds a signal that is
    constant within episodes, hence very slow, and takes features from position and heading.
    Files without the ``has_target`` entry (collected before it existed) are not checked.
    Returns whether it warned.
    """
    if "has_target" not in data.files or not bool(data["has_target"]):
        return False
    env_id = str(data["env_id"]) if "env_id" in data.files else None
    fix = TARGET_FREE_ENV.get(env_id, "the target-free variant of its layout")
    seed = f" --seed {int(data['seed'])}" if "seed" in data.files else ""
    print(
        f"warning: {path} was collected in {env_id or 'an environment with a target'}, which "
        "places the red box; hSFA and PCA are fitted and analysed on target-free frames, as in "
        f"the paper: collect them with python -m envs.collect --env {fix}{seed} --out ...",
        file=sys.stderr,
    )
    return True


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
        warn_if_target_data(path, data)
        frames, starts = data["observations"], data["episode_starts"]
    if max_frames is not None:
        frames, starts = frames[:max_frames], starts[:max_frames]
    if frames.ndim != 4 or frames.dtype != np.uint8:
        raise ValueError(
            f"{path}: expected (T, H, W, C) uint8 frames, got {frames.shape} {frames.dtype}"
        )
    return frames, starts


def valid_turn_weight(weight: float) -> bool:
    """Whether ``weight`` can weight turns: a positive, finite number."""
    return weight > 0 and bool(np.isfinite(weight))


def turn_weights(
    actions: np.ndarray, weight: float, episode_starts: np.ndarray | None = None
) -> np.ndarray:
    """(T,) float64 per-frame weights: ``weight`` for the frames a turn reached, 1 otherwise.

    ``actions[t]`` is the action taken at frame t (as ``envs.collect`` records it), so frame
    t + 1 was reached by a turn when ``actions[t]`` is one of :data:`TURN_ACTIONS`; the first
    frame of an episode was reached by a reset and keeps weight 1.
    """
    if not valid_turn_weight(weight):
        raise ValueError(f"the turn weight must be a positive number, got {weight}")
    actions = np.asarray(actions)
    weights = np.ones(len(actions))
    weights[1:][np.isin(actions[:-1], TURN_ACTIONS)] = weight
    if episode_starts is not None:
        weights[np.asarray(episode_starts, bool)] = 1.0
    return weights


def no_actions_message(path: str | Path) -> str:
    """The error for a file without the ``actions`` that turn weights are computed from."""
    return (
        f"{path} records no actions, which --turn-weight needs: collect it again "
        "with python -m envs.collect"
    )


def load_actions(path: str | Path, n_frames: int) -> np.ndarray:
    """The first ``n_frames`` recorded ``actions`` of a collect npz."""
    with np.load(path) as data:
        if "actions" not in data.files:
            raise ValueError(no_actions_message(path))
        return data["actions"][:n_frames]


def input_shape_of(frames: np.ndarray) -> tuple[int, int, int]:
    """(C, H, W) of channels-last (T, H, W, C) frames."""
    _, h, w, c = frames.shape
    return c, h, w


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.fit_hsfa",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--data", required=True, help="npz written by envs.collect")
    parser.add_argument("--out", required=True, help="where to save the fitted model (.pt)")
    parser.add_argument("--frames", type=int, default=None, help="use only the first N frames")
    parser.add_argument("--batch-size", type=int, default=256, help="frames per fitting chunk")
    parser.add_argument("--seed", type=int, default=0, help="seed of the fitting noise")
    parser.add_argument(
        "--turn-weight",
        type=float,
        default=None,
        help="weight of the frames a turn reached (learning-rate adaptation; needs recorded "
        "actions; default: none, the paper's fit)",
    )
    parser.add_argument("--device", default="auto", help="torch device (auto: CUDA if available)")
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.turn_weight is not None and not valid_turn_weight(args.turn_weight):
        parser.error(f"--turn-weight must be a positive number, got {args.turn_weight}")
    try:
        frames, starts = load_frames(args.data, args.frames)
        weights = None
        if args.turn_weight is not None:
            weights = turn_weights(load_actions(args.data, len(frames)), args.turn_weight, starts)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    device = get_device(args.device)
    model = HSFA.paper(input_shape=input_shape_of(frames)).to(device)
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


if __name__ == "__main__":
    main()
