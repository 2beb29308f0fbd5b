"""What the features of hSFA, PCA or a trained agent's CNN encode: the paper's analysis.

    python -m experiments.analyze --extractor hsfa --model models/starmaze_hsfa.pt \\
        --data data/starmaze_test.npz --out reports/starmaze_hsfa
    python -m experiments.analyze --extractor pca --model models/starmaze_pca.pt \\
        --data data/starmaze_test.npz --out reports/starmaze_pca
    python -m experiments.analyze --extractor naturecnn --model runs/StarMazeArm_naturecnn_s0 \\
        --data data/starmaze_test.npz --out reports/starmaze_naturecnn

The test set is an ``envs.collect`` file, collected like the training set with another seed.
For a trained agent (``naturecnn`` or ``customcnn``; ``--model`` is its run directory or SB3
zip), the CNN's outputs are reduced by PCA to 32 ordered components, fitted on the first half
of the test set, as the paper does to order and display NatureCNN's 512 features.

Writes into ``--out``: ``feature_maps.png`` (the first 6 features over the layout's top
view), ``heading_maps.png`` (one feature split into 6 heading sectors), ``heading.png`` (true
against reconstructed heading), ``delta_values.png``, ``features.npz`` (the features with
positions and headings) and ``summary.json``. Heading and position are read out by regressions
fitted on the first half of the test set and scored on the second
(:mod:`experiments.analysis.decoding`), and so is the room of each frame (the layout's rooms:
a StarMaze arm or the hub, a WallGap half, a coloured room), by its balanced accuracy. For
hSFA and PCA, ``--box-views`` views of the task's red box, which the models never saw, are
rendered with and without it: how far the box moves the features, beside how far apart two
test frames' features lie.
For an hSFA, ``--per-layer`` also reads heading from every layer's output (``heading_by_layer``
in the summary), which shows where in the hierarchy heading information is lost.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor
from tqdm.auto import tqdm

import envs
from envs.dataset import RandomWalk, read_dataset
from experiments.analysis.decoding import (
    FIT_FRACTION,
    KNN_NEIGHBORS,
    HeadingReconstruction,
    box_sensitivity,
    decode_position,
    decode_room,
    feature_slowness,
    heading_feature_r2,
    leading_components,
    reconstruct_heading,
    split_index,
)
from experiments.analysis.features import (
    Extract,
    agent_features_extractor,
    compute_features,
    fitted_model,
    reduce_by_pca,
)
from experiments.cli.interrupts import run_command
from experiments.cli.options import non_negative_int, output_folder, positive_int, torch_device
from experiments.registry import EXTRACTORS, FITTED, TASKS, Layout, layout_of
from experiments.reporting import figures
from experiments.reporting.records import AnalysisSummary
from experiments.runs.files import RunFiles, analysis_summary, atomic_folder, writing
from torch_sfa import HSFA

__all__ = ["analyze", "heading_by_layer", "main"]

N_MAPPED = 6  # features drawn over the top view
BOX_VIEWS = 200  # --box-views' default
#: the figures :func:`analyze` draws, by kind
FIGURES = {
    "feature_maps": "feature_maps.png",
    "heading_maps": "heading_maps.png",
    "heading": "heading.png",
    "delta_values": "delta_values.png",
}


@torch.no_grad()
def heading_by_layer(
    model: HSFA,
    test_set: RandomWalk,
    batch_size: int = 512,
    device: torch.device | str = "cpu",
    fit_fraction: float = FIT_FRACTION,
) -> list[dict[str, Any]]:
    """The paper's linear heading read-out from every layer of a fitted hSFA.

    Each layer's output (``HSFA.layer_outputs``) is flattened (layer 1 of the paper's network:
    11 x 15 x 32 = 5,280 values, layer 2: 800, the top: the 32 features) and regressed like the
    features, which shows at which stage of the hierarchy heading information is lost. The
    outputs are kept in float32 (layer 1 of 80,000 frames: 1.7 GB), so the top layer's row
    agrees with the features' own read-out to about 1e-7 degrees.
    A layer with more values than the fitting rows determine (a small test set) is read
    through its leading principal components instead (``"principal_components"``: how many).
    Returns one ``{"layer", "n_values", "mean_error_deg", "median_error_deg"}`` per layer.
    """
    frames = test_set.observations
    outputs: list[np.ndarray] = []
    for start in tqdm(range(0, len(frames), batch_size), desc="layer outputs", unit="batch"):
        batch = torch.from_numpy(frames[start : start + batch_size]).to(device)
        for i, y in enumerate(model.layer_outputs(batch.permute(0, 3, 1, 2))):
            y = y.reshape(len(y), -1).cpu().numpy()
            if start == 0:
                outputs.append(np.empty((len(frames), y.shape[1]), np.float32))
            outputs[i][start : start + len(y)] = y
    rows = []
    cut = split_index(len(frames), fit_fraction)
    for i, values in enumerate(outputs, 1):
        row: dict[str, Any] = {"layer": i, "n_values": values.shape[1]}
        if values.shape[1] > cut - 2:  # more values than the fitting rows determine
            values = leading_components(values, cut, cut - 2)
            row["principal_components"] = values.shape[1]
        heading = reconstruct_heading(values, test_set.headings, fit_fraction)
        rows.append(
            {
                **row,
                "mean_error_deg": heading.mean_error_deg,
                "median_error_deg": heading.median_error_deg,
            }
        )
    return rows


def analyze(
    features: np.ndarray,
    test_set: RandomWalk,
    out: Path,
    top_view: figures.TopView,
    name: str,
    heading_feature: int | None = None,
    fit_fraction: float = FIT_FRACTION,
    knn_neighbors: int = KNN_NEIGHBORS,
    rooms: np.ndarray | None = None,
    box_views: tuple[str, np.ndarray, np.ndarray] | None = None,
) -> dict[str, Any]:
    """All read-outs and figures of one set of features; returns the summary (no model info).

    Args:
        features: (T, F) features of ``test_set``'s frames.
        out: folder for the figures (created).
        name: what the features are, for the figure titles ("hSFA, StarMaze").
        heading_feature: 1-based feature shown split by heading; None picks the feature
            whose variance sin and cos of the heading explain best.
        rooms: (T,) the layout's room of each frame (``envs.room_index``); None: no room
            read-out.
        box_views: ``(task, with_box, without)``: (N, F) features of ``envs.box_views``' N
            views of ``task``'s box and of the same poses without it; None: the box's effect
            is not measured.
    """
    out.mkdir(parents=True, exist_ok=True)
    n_features = features.shape[1]
    heading = reconstruct_heading(features, test_set.headings, fit_fraction)
    heading_knn = reconstruct_heading(features, test_set.headings, fit_fraction, knn_neighbors)
    r2_heading = heading_feature_r2(features, test_set.headings)
    if heading_feature is None:
        heading_feature = int(np.argmax(r2_heading)) + 1
    elif not 1 <= heading_feature <= n_features:
        raise ValueError(f"heading_feature must be in 1..{n_features}, got {heading_feature}")
    room = None if rooms is None else _room_readout(features, rooms, fit_fraction, knn_neighbors)
    varies, deltas, whitened = feature_slowness(features, test_set.episode_starts)
    _plot(out, features, test_set, top_view, name, heading_feature, heading, deltas)
    return {
        "frames": len(test_set),
        "fit_frames": heading.n_fit,
        "n_features": n_features,
        "heading": {
            "mean_error_deg": heading.mean_error_deg,
            "median_error_deg": heading.median_error_deg,
            "knn_mean_error_deg": heading_knn.mean_error_deg,
            "knn_median_error_deg": heading_knn.median_error_deg,
        },
        "position": _position_readout(features, test_set.positions, fit_fraction, knn_neighbors),
        "room": room,
        "box": None if box_views is None else _box_readout(*box_views, features),
        "heading_feature": {
            "feature": heading_feature,
            "r2": float(r2_heading[heading_feature - 1]),
        },
        "heading_r2_per_feature": [round(float(v), 4) for v in r2_heading],
        "constant_features": int(n_features - varies.sum()),
        "delta_values": [round(float(v), 6) for v in deltas],
        "whitened_slowness": None if whitened is None else round(whitened, 6),
        "figures": dict(FIGURES),
    }


def _position_readout(
    features: np.ndarray, positions: np.ndarray, fit_fraction: float, k: int
) -> dict[str, Any]:
    """summary.json's "position"."""
    position = decode_position(features, positions, fit_fraction, k)
    return {
        "r2_linear": position.r2_linear,
        "r2_knn": position.r2_knn,
        "mean_error_linear": position.mean_error_linear,
        "mean_error_knn": position.mean_error_knn,
        "mean_error_constant": position.mean_error_constant,
        "knn_neighbors": position.k,
    }


def _room_readout(
    features: np.ndarray, rooms: np.ndarray, fit_fraction: float, k: int
) -> dict[str, Any] | None:
    """summary.json's "room" (None, said, where the test set leaves too few rooms)."""
    try:
        room = decode_room(features, rooms, fit_fraction, k)
    except ValueError as err:
        print(f"no room read-out: {err}")
        return None
    return {
        "balanced_accuracy_linear": room.balanced_accuracy_linear,
        "balanced_accuracy_knn": room.balanced_accuracy_knn,
        "chance": room.chance,
        "recall_linear": [None if np.isnan(v) else round(float(v), 4) for v in room.recall_linear],
        "rooms": room.rooms.tolist(),
        "frames": room.frames.tolist(),
        "knn_neighbors": room.k,
    }


def _box_readout(
    task: str, with_box: np.ndarray, without: np.ndarray, test_features: np.ndarray
) -> dict[str, Any]:
    """summary.json's "box" (its ratio None where the test features are all equal)."""
    box = box_sensitivity(with_box, without, test_features)
    return {
        "task": task,
        "views": box.views,
        "change": box.change,
        "test_distance": box.test_distance,
        "ratio": None if np.isnan(box.ratio) else box.ratio,
    }


def _plot(
    out: Path,
    features: np.ndarray,
    test_set: RandomWalk,
    top_view: figures.TopView,
    name: str,
    heading_feature: int,
    heading: HeadingReconstruction,
    deltas: Tensor,
) -> None:
    """The four figures of :func:`analyze` in ``out``."""
    n_features = features.shape[1]
    figures.plot_feature_maps(
        out / FIGURES["feature_maps"],
        test_set.positions,
        features,
        top_view,
        f"{name}: first {min(N_MAPPED, n_features)} features ({len(test_set)} test frames)",
        N_MAPPED,
    )
    figures.plot_heading_maps(
        out / FIGURES["heading_maps"],
        test_set.positions,
        test_set.headings,
        features[:, heading_feature - 1],
        top_view,
        f"{name}: feature {heading_feature} by heading sector (green arrow: sector centre)",
    )
    figures.plot_heading_scatter(
        out / FIGURES["heading"],
        heading.true,
        heading.predicted,
        f"{name}: heading from {n_features} features\nmean error "
        f"{heading.mean_error_deg:.1f}\u00b0, median {heading.median_error_deg:.1f}\u00b0",
    )
    figures.plot_delta_values(out / FIGURES["delta_values"], deltas.numpy(), f"{name}: slowness")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.analyze",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--extractor", required=True, choices=EXTRACTORS)
    parser.add_argument(
        "--model",
        required=True,
        type=Path,
        help="hsfa/pca: the fitted model (.pt); hsfa-online: its run directory (or the run's "
        "feature_model.pt); the CNNs: a run directory or SB3 zip",
    )
    parser.add_argument("--data", required=True, type=Path, help="test set from envs.collect")
    parser.add_argument(
        "--out", required=True, type=output_folder, help="folder for figures and summary"
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="replace an earlier analysis in --out"
    )
    parser.add_argument(
        "--env",
        default=None,
        help="gymnasium id of the layout for the top view (default: from the --data file name, "
        "e.g. starmaze_test.npz -> MiniWorld-StarMaze-v0, or from the agent's run)",
    )
    parser.add_argument(
        "--frames", type=positive_int, default=None, help="use the first N test frames"
    )
    parser.add_argument(
        "--heading-feature",
        type=positive_int,
        default=None,
        help="1-based feature to split by heading (default: the one heading explains best)",
    )
    _add_readout_options(parser)
    parser.add_argument(
        "--batch-size", type=positive_int, default=512, help="frames per forward pass"
    )
    parser.add_argument(
        "--device", type=torch_device, default="cpu", help="torch device for the features"
    )
    parser.add_argument(
        "--threads", type=non_negative_int, default=0, help="torch CPU threads (0: default)"
    )
    return parser


def _add_readout_options(parser: argparse.ArgumentParser) -> None:
    """The options of the read-outs beyond the paper's: kNN, per layer, the box."""
    parser.add_argument(
        "--knn-neighbors", type=positive_int, default=KNN_NEIGHBORS, help="k of the kNN decoder"
    )
    parser.add_argument(
        "--per-layer",
        action="store_true",
        help="hsfa only: also read heading linearly from every layer's output, to see where "
        "the hierarchy loses it (a minute or two more for 80,000 frames)",
    )
    parser.add_argument(
        "--box-views",
        type=non_negative_int,
        default=BOX_VIEWS,
        help="hsfa/pca: views of the red box of the layout's first task in "
        "experiments.registry.TASKS (StarMazeArm, WallGap, FourColoredRooms), each rendered "
        f"again without the box, to measure how far it moves the features (default {BOX_VIEWS}; "
        "0: none)",
    )


def _resolve_env(args: argparse.Namespace, data_env: str | None, run_env: str | None) -> str | None:
    """--env, else the layout of the data file (its env_id, else its name), else the run's."""
    if args.env is not None:
        given, recorded = layout_of(args.env), layout_of(data_env)
        if given is not None and recorded is not None and given != recorded:
            print(
                f"warning: --env {args.env} is not the layout {args.data} was collected in "
                f"({data_env}): positions are drawn on {args.env}'s floor",
                file=sys.stderr,
            )
        return args.env
    layout = layout_of(data_env, args.data.name, run_env)
    return None if layout is None else layout.env_id


def _top_view(env_id: str | None, positions: np.ndarray) -> figures.TopView:
    if env_id is None:
        print("no layout known (pass --env): drawing positions without a top view")
        return figures.TopView.around(positions)
    try:
        return figures.TopView.of(env_id)
    except Exception as err:  # any rendering failure: the numbers matter more than the image
        print(f"could not render the top view of {env_id} ({err}); drawing positions only")
        return figures.TopView.around(positions)


def _rooms(env_id: str | None, positions: np.ndarray) -> np.ndarray | None:
    """(T,) the room of each position in the layout ``env_id`` (None, said, if unknown)."""
    if env_id is None:
        return None
    try:
        return envs.room_index(env_id, positions)
    except Exception as err:  # as the top view: the other read-outs matter more
        print(f"could not make {env_id} to find its rooms ({err}); no room read-out")
        return None


def _box_features(
    extract: Extract, network: str, layout: Layout | None, args: argparse.Namespace
) -> tuple[str, np.ndarray, np.ndarray] | None:
    """``(task, with_box, without)``: the features of ``--box-views`` views of the box in the
    layout's first task, and of the same poses without it (None: no layout, no views, or a
    CNN, whose features the read-outs see reduced by a PCA of the test set's)."""
    task = next((t for t in TASKS.values() if layout is not None and t.layout == layout), None)
    if task is None or args.box_views == 0 or network not in FITTED:
        return None
    try:
        views = envs.box_views(task.env_id, args.box_views)
    except Exception as err:  # as the top view: the other read-outs matter more
        print(f"could not render {task.env_id}'s box ({err}); its effect is not measured")
        return None
    features = [
        compute_features(extract, v, args.batch_size, args.device, desc=f"box views, {part}")
        for v, part in zip(views, ("with", "without"), strict=True)
    ]
    return task.env_id, *features


def print_summary(summary: dict[str, Any]) -> None:
    h, p = summary["heading"], summary["position"]
    d = np.asarray(summary["delta_values"])
    constant = summary.get("constant_features", 0)
    dead = f" varying features; {constant} are constant" if constant else ""
    w = summary["whitened_slowness"]
    whitened = "undefined (collinear features)" if w is None else f"{w:.4f}"
    print(
        f"{summary['extractor']} on {summary['data']} ({summary['frames']} frames, regressions "
        f"fitted on the first {summary['fit_frames']}):\n"
        f"  heading error      mean {h['mean_error_deg']:6.2f} deg, "
        f"median {h['median_error_deg']:6.2f} deg (kNN instead of linear: mean "
        f"{h['knn_mean_error_deg']:.2f}, median {h['knn_median_error_deg']:.2f})\n"
        f"  position, linear   R^2 {p['r2_linear']:.3f}, mean error {p['mean_error_linear']:.2f}\n"
        f"  position, {p['knn_neighbors']}-NN    R^2 {p['r2_knn']:.3f}, "
        f"mean error {p['mean_error_knn']:.2f} (guessing the mean: {p['mean_error_constant']:.2f})"
        f"\n  delta values       {d[0]:.4f} (first) .. {d[-1]:.4f} (last of {len(d)}{dead}), "
        f"median {np.median(d):.4f}; whitened together {whitened} (trace(C^-1 C_dot) / F)\n"
        f"  heading maps       feature {summary['heading_feature']['feature']} "
        f"(heading explains {summary['heading_feature']['r2']:.0%} of its variance)"
    )
    if (b := summary.get("box")) is not None:
        ratio = "–" if b["ratio"] is None else f"{b['ratio']:.2f}"
        print(
            f"  box in view        moves the features {b['change']:.3f} (mean, {b['views']} "
            f"views of {b['task']}); two test frames lie {b['test_distance']:.3f} apart: "
            f"{ratio} times as far"
        )
    if (r := summary.get("room")) is not None:
        frames = " / ".join(f"{n:,}" for n in r["frames"])
        print(
            f"  room, balanced     logistic {r['balanced_accuracy_linear']:.3f}, "
            f"{r['knn_neighbors']}-NN {r['balanced_accuracy_knn']:.3f} (chance {r['chance']:.3f}; "
            f"rooms {r['rooms']} hold {frames} frames)\n"
            f"  room, by room      logistic names right "
            + " / ".join("–" if v is None else f"{v:.2f}" for v in r["recall_linear"])
        )
    for row in summary.get("heading_by_layer", ()):
        pcs = row.get("principal_components")
        through = f" (their {pcs} leading principal components)" if pcs else ""
        print(
            f"  heading, layer {row['layer']}  from its {row['n_values']} outputs{through}: "
            f"mean {row['mean_error_deg']:.2f} deg, median {row['median_error_deg']:.2f} deg"
        )


def _check_out(out: Path, overwrite: bool) -> None:
    """ValueError unless ``out`` is new, empty, or (with ``overwrite``) an earlier analysis:
    the folder is replaced whole, so one holding other files is never taken for one."""
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not analysis_summary(out).is_file():
        raise ValueError(f"{out} holds files but no analysis (summary.json): name a new folder")
    if not overwrite:
        raise ValueError(f"{out} holds an earlier analysis: pass --overwrite to replace it")


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = build_parser()
    args = parser.parse_args(argv)
    least, network = _check_args(parser, args)
    began = time.perf_counter()
    try:
        test_set = _read_test_set(args, least)
        fit_rows = split_index(len(test_set))
        extract, model, model_info, run_env = _load_extractor(args, network)
        _check_out(args.out, args.overwrite)
        features = compute_features(
            extract, test_set.observations, args.batch_size, args.device, desc=args.extractor
        )
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    computed = time.perf_counter() - began
    if not np.isfinite(features).all():
        sys.exit(f"error: the {args.extractor} features contain NaN or inf")
    features, extra = _reduced_features(args, network, features, fit_rows, model, test_set)

    env_id = _resolve_env(args, test_set.env_id, run_env)
    layout = layout_of(env_id)
    name = EXTRACTORS[args.extractor].title
    if layout is not None:
        name += f", {layout.title}"
    with writing(args.out, parser), atomic_folder(args.out) as folder:
        results = analyze(
            features,
            test_set,
            folder,
            _top_view(env_id, test_set.positions),
            name,
            heading_feature=args.heading_feature,
            knn_neighbors=args.knn_neighbors,
            rooms=_rooms(env_id, test_set.positions),
            box_views=_box_features(extract, network, layout, args),
        )
        seconds = {"features": round(computed, 1), "total": round(time.perf_counter() - began, 1)}
        summary = {
            "extractor": args.extractor,
            **model_info,
            "data": str(args.data),
            "env": env_id,
            "layout": None if layout is None else layout.name,
            **results,
            **extra,
            "seconds": seconds,
        }
        _save_features(folder / "features.npz", features, test_set)
        AnalysisSummary.from_dict(summary).write(analysis_summary(folder))
    print_summary(summary)
    print(f"wrote {args.out}/summary.json and figures in {summary['seconds']['total']:.0f} s")
    return summary


def _check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[int, str]:
    """Set the torch threads and check the options (``parser.error`` otherwise); returns the
    fewest frames the read-outs take and the extractor's architecture."""
    if args.threads:
        torch.set_num_threads(args.threads)
    least = max(4, 2 * args.knn_neighbors)  # the decoders fit on the first half
    if args.frames is not None and args.frames < least:
        parser.error(
            f"--frames {args.frames} is too few: the read-outs fit on half of the frames, with "
            f"{args.knn_neighbors} neighbours (--knn-neighbors); pass at least {least}"
        )
    network = EXTRACTORS[args.extractor].architecture  # hsfa-online: an hSFA model file
    if args.per_layer and network != "hsfa":
        parser.error(f"--per-layer reads the layers of an hSFA, not of {args.extractor}")
    return least, network


def _read_test_set(args: argparse.Namespace, least: int) -> RandomWalk:
    """The first ``--frames`` of ``--data``; ValueError when fewer than ``least``."""
    test_set = read_dataset(args.data, args.frames)
    if len(test_set) < least:
        raise ValueError(
            f"{args.data} has {len(test_set)} frames, too few for the read-outs (they fit "
            f"on half, with {args.knn_neighbors} neighbours); pass a test set of at least "
            f"{least}"
        )
    return test_set


def _load_extractor(
    args: argparse.Namespace, network: str
) -> tuple[Extract, Any, dict[str, Any], str | None]:
    """``(extract, model, model_info, run_env)`` of ``--model``: what computes the features,
    the fitted model (None for an agent's CNN), what the summary says of it, and the agent's
    env (None for a fitted model). ValueError when an agent's CNN is not ``--extractor``."""
    model_info: dict[str, Any] = {"model": str(args.model)}
    if network in FITTED:
        path, run = args.model, RunFiles(args.model)
        kind = run.read_settings().get("extractor") if run.settings.is_file() else None
        if path.is_dir() and kind not in (None, args.extractor):
            raise ValueError(
                f"--model {path} is a run of the {kind} extractor, not of {args.extractor}: "
                f"pass --extractor {kind}"
            )
        if path.is_dir() and run.feature_model.is_file():  # a run's hSFA
            path = run.checked_feature_model()
        model = fitted_model(network, path).to(args.device)
        if getattr(model, "finetune_result", None) is not None:
            model_info["finetuned"] = model.finetune_result.summary()
        return model, model, model_info, None
    extract, model_info = agent_features_extractor(args.model, args.device)
    run_env = model_info.pop("env")
    found = model_info["extractor_class"]
    if found.lower() != network:
        raise ValueError(
            f"{args.model} has a {found} features extractor, not {args.extractor}"
            + (f"; pass --extractor {found.lower()}" if found.lower() in EXTRACTORS else "")
        )
    return extract, None, model_info, run_env


def _reduced_features(
    args: argparse.Namespace,
    network: str,
    features: np.ndarray,
    fit_rows: int,
    model: Any,
    test_set: RandomWalk,
) -> tuple[np.ndarray, dict[str, Any]]:
    """``(features, extra)``: an agent's (T, 512) CNN features reduced by PCA fitted on the
    first ``fit_rows`` (a fitted model's unchanged), and what the summary adds about them
    (PCA's explained variance, ``--per-layer``'s heading by layer)."""
    extra: dict[str, Any] = {}
    if network not in FITTED:
        extra["raw_features"] = features.shape[1]
        with warnings.catch_warnings(record=True) as caught:  # PCA's words: said in ours below
            warnings.simplefilter("always")
            features, ratio = reduce_by_pca(features, fit_rows)
        if caught:
            print(
                f"warning: the CNN's {extra['raw_features']} features vary in fewer than "
                f"{features.shape[1]} directions on the {fit_rows} fitting frames (untrained or "
                "dead units, or too few frames): the flat principal components read out as "
                "noise; a trained agent or more --frames helps",
                file=sys.stderr,
            )
        extra["pca_explained_variance_ratio"] = [round(float(r), 5) for r in ratio]
    elif hasattr(model, "pca"):  # an ImagePCA: its own components' shares
        ratio = model.pca.explained_variance_ratio.double().cpu().numpy()
        extra["pca_explained_variance_ratio"] = [round(float(r), 5) for r in ratio]
    if args.per_layer:
        extra["heading_by_layer"] = heading_by_layer(model, test_set, args.batch_size, args.device)
    return features, extra


def _save_features(path: Path, features: np.ndarray, test_set: RandomWalk) -> None:
    """The (T, F) features as float32, with the test set's positions, headings and starts."""
    np.savez(
        path,
        features=features.astype(np.float32),
        positions=test_set.positions,
        headings=test_set.headings,
        episode_starts=test_set.episode_starts,
    )


if __name__ == "__main__":
    run_command(main, "python -m experiments.analyze")
