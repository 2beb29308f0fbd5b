"""Benchmark: torch_sfa's hSFA beside sklearn-sfa 0.1.6 and SB3's NatureCNN, in one process.

On the same Miniworld frames it measures, for the paper's network on 60 x 80 x 3 images:
fit throughput, transform throughput at batch 1 and 256, the fraction of this machine's
matrix-multiply rate the fit reaches, and the slowness (mean delta value) of the 32 outputs on
held-out frames. A second process fits 80,000 frames and reports its peak memory.

    python -m experiments.bench_hsfa [--data data/starmaze_train.npz] [--memory-frames 80000]

sklearn-sfa is an optional extra (``pip install -e '.[bench]'``, or ``make bench``).
``--reference DIR`` also times the forward of another version of the library (a ``torch_sfa``
package folder, e.g. from ``git worktree add /tmp/ref <commit>``) on the same fitted weights,
in the same process, for a before/after ratio.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import resource
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from envs.dataset import read_dataset
from experiments.cli.interrupts import run_command
from experiments.cli.machine import cpu_model
from experiments.cli.options import positive_int
from experiments.registry import PAPER_FRAMES
from torch_sfa import HSFA, delta_values

PAPER_LAYERS_SKSFA = [(10, 10, 5, 5, 32, 2), (3, 3, 2, 3, 32, 2)]


def load_frames(path: Path | None, n: int, env_id: str, seed: int) -> dict[str, np.ndarray]:
    """The first ``n`` rows of a collected ``.npz``, or ``n`` freshly collected rows."""
    if path is not None:
        walk = read_dataset(path, n, fields=("observations", "episode_starts"))
        return {"observations": walk.observations, "episode_starts": walk.episode_starts}
    from envs.walk import collect

    arrays, _ = collect(env_id, n, seed=seed, progress=False)
    return arrays


def timed(fn: Callable[[], object], repeat: int = 1) -> float:
    """Best wall time of ``repeat`` calls, in seconds."""
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def matmul_rate() -> float:
    """FLOP/s of a float32 Gram product shaped like the fit's largest ones."""
    x = torch.randn(256 * 165, 560)
    x.T @ x
    seconds = timed(lambda: x.T @ x, repeat=3)
    return 2 * x.shape[0] * x.shape[1] ** 2 / seconds


def nominal_fit_flops(model: HSFA) -> float:
    """Dense multiply-adds per frame of the fit's Gram products (C and C_dot of every SFA)."""
    total = 0
    for layer in model.layers:
        for sfa in (layer.reduce, layer.extract):
            total += 2 * 2 * layer.n_positions * sfa.in_features**2
    return float(total)


def per_frame_rates(
    runs: dict[str, tuple[Callable[[np.ndarray], object], np.ndarray, int]], rounds: int = 3
) -> dict[str, float]:
    """Frames per second of each ``fn`` applied to consecutive batches of its frames.

    ``runs`` maps a name to ``(fn, frames, batch)``. The runs take turns, ``rounds`` times,
    and each keeps its best round, so that a slow spell of a shared machine does not fall
    on one side of a ratio only. Each run starts after a pause, once the worker threads of
    the previous library (OpenBLAS, OpenMP) have stopped spinning.
    """
    batches = {k: [f[i : i + b] for i in range(0, len(f), b)] for k, (_, f, b) in runs.items()}
    for k, (fn, _, _) in runs.items():
        for b in batches[k]:  # warm-up: allocations and kernel choices for every shape
            fn(b)
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(rounds):
        for k, (fn, _, _) in runs.items():
            time.sleep(1.0)
            seconds = timed(lambda fn=fn, k=k: [fn(b) for b in batches[k]])
            best[k] = min(best[k], seconds)
    return {k: len(runs[k][1]) / best[k] for k in runs}


def import_reference(package: Path):
    """The ``torch_sfa`` package in folder ``package``, imported as ``torch_sfa_reference``."""
    init = package / "__init__.py"
    if not init.is_file():
        raise FileNotFoundError(f"{package} is not a torch_sfa package folder (no __init__.py)")
    spec = importlib.util.spec_from_file_location(
        "torch_sfa_reference", init, submodule_search_locations=[str(package)]
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def memory_run(path: Path | None, frames: int, env_id: str) -> None:
    """In this process: fit ``frames`` frames and print peak RSS as JSON (used via --_memory)."""
    if path is not None:
        walk = read_dataset(path, frames, fields=("observations", "episode_starts"))
        obs, starts = walk.observations, walk.episode_starts
    else:
        sample = load_frames(None, 5000, env_id, seed=1)
        reps = -(-frames // 5000)
        obs = np.concatenate([sample["observations"]] * reps)[:frames]
        starts = np.zeros(frames, bool)
        starts[::5000] = True
    start = time.perf_counter()
    HSFA.paper().fit(obs, starts, progress=False)
    seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(json.dumps({"frames": frames, "seconds": seconds, "peak_bytes": peak}))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.bench_hsfa",
        description=__doc__,
        formatter_class=argparse.RawTextHelpFormatter,
    )
    parser.add_argument("--data", type=Path, help="collected .npz (default: collect frames now)")
    parser.add_argument("--env", default="MiniWorld-StarMaze-v0", help="env to collect from")
    parser.add_argument(
        "--fit-frames", type=positive_int, default=2000, help="frames both fits use"
    )
    parser.add_argument("--test-frames", type=positive_int, default=1500, help="held-out frames")
    parser.add_argument(
        "--memory-frames",
        type=int,
        default=PAPER_FRAMES,
        help="frames of the peak-memory fit (0: skip)",
    )
    parser.add_argument(
        "--rounds", type=positive_int, default=5, help="interleaved rounds of the transform timings"
    )
    parser.add_argument("--skip-sksfa", action="store_true", help="torch_sfa and NatureCNN only")
    parser.add_argument(
        "--reference",
        type=Path,
        help="a torch_sfa package folder of another version: its forward on the same weights",
    )
    parser.add_argument("--json", type=Path, help="also write the figures here")
    parser.add_argument("--_memory", action="store_true", help=argparse.SUPPRESS)
    return parser


def main(argv: list[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.data is not None and not args.data.is_file():
        parser.error(
            f"--data {args.data}: no such file (an envs.collect .npz; leave --data out to "
            "collect frames now)"
        )
    if args._memory:
        memory_run(args.data, args.memory_frames, args.env)
        return

    torch.manual_seed(0)
    n_fit = args.fit_frames
    train, train_starts, test, test_starts = split_frames(args)
    figures: dict[str, float] = {}
    model = fit_hsfa(train, train_starts, n_fit, figures)
    torch_transform = hsfa_forward(model)
    figures["torch_test_delta"] = delta_values(torch_transform(test), test_starts).mean().item()
    cnn_forward = nature_cnn_forward()
    runs = {
        "torch_fps_b1": (torch_transform, test[:300], 1),
        "torch_fps_b256": (torch_transform, test, 256),
        "cnn_fps_b1": (cnn_forward, test[:300], 1),
        "cnn_fps_b256": (cnn_forward, test, 256),
    }
    if args.reference is not None:
        reference_transform = hsfa_forward(reference_model(args.reference, model))
        same = torch.equal(reference_transform(test[:64]), torch_transform(test[:64]))
        print(f"reference {args.reference}: {'the same' if same else 'DIFFERENT'} outputs")
        runs["ref_fps_b1"] = (reference_transform, test[:300], 1)
        runs["ref_fps_b256"] = (reference_transform, test, 256)
    if not args.skip_sksfa:
        runs.update(fit_sksfa(train, test, test_starts, n_fit, figures))
    print(f"transform throughput: {args.rounds} interleaved rounds, best of each ...")
    figures.update(per_frame_rates(runs, rounds=args.rounds))

    report(figures, args)
    if args.memory_frames:
        figures.update(memory_figures(args))
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))


def split_frames(args: argparse.Namespace) -> tuple[np.ndarray, ...]:
    """``(train, train_starts, test, test_starts)``: the first ``--fit-frames`` frames
    (N, H, W, C) to fit and the ``--test-frames`` after them, each with its (N,) episode
    starts (the held-out part starts an episode)."""
    n_fit = args.fit_frames
    data = load_frames(args.data, n_fit + args.test_frames, args.env, seed=0)
    obs, starts = data["observations"], data["episode_starts"]
    train, test = obs[:n_fit], obs[n_fit:]
    test_starts = starts[n_fit:].copy()
    test_starts[0] = True
    print(f"frames: {n_fit} to fit, {len(test)} held out, shape {obs.shape[1:]} {obs.dtype}")
    return train, starts[:n_fit], test, test_starts


def fit_hsfa(train: np.ndarray, starts: np.ndarray, n_fit: int, figures: dict[str, float]) -> HSFA:
    """The paper's hSFA fitted on ``train``; adds its fit rate and this machine's matmul rate
    to ``figures``."""
    model = HSFA.paper()
    fit_s = timed(lambda: model.fit(train, starts, progress=False))
    figures["torch_fit_fps"] = n_fit / fit_s
    gemm = matmul_rate()
    figures["matmul_gflops"] = gemm / 1e9
    figures["fit_gflops_nominal"] = nominal_fit_flops(model) * n_fit / fit_s / 1e9
    return model


def hsfa_forward(model: torch.nn.Module) -> Callable[[np.ndarray], torch.Tensor]:
    """``model``'s outputs (B, 32) of uint8 frames (B, H, W, C), without gradients."""

    def forward(batch: np.ndarray) -> torch.Tensor:
        with torch.no_grad():
            return model(torch.from_numpy(batch).permute(0, 3, 1, 2))

    return forward


def nature_cnn_forward() -> Callable[[np.ndarray], torch.Tensor]:
    """A fresh NatureCNN's features (B, 512) of uint8 frames (B, 60, 80, 3)."""
    from gymnasium import spaces
    from stable_baselines3.common.torch_layers import NatureCNN

    cnn = NatureCNN(spaces.Box(0, 255, (3, 60, 80), np.uint8), features_dim=512).eval()

    def forward(batch: np.ndarray) -> torch.Tensor:
        with torch.no_grad():
            return cnn(torch.from_numpy(batch).permute(0, 3, 1, 2).float() / 255)

    return forward


def reference_model(package: Path, model: HSFA) -> torch.nn.Module:
    """The paper's hSFA of the torch_sfa in folder ``package``, with ``model``'s weights."""
    reference = import_reference(package).HSFA.paper()
    reference.load_state_dict(model.state_dict())
    reference.input_max = model.input_max
    return reference.eval()


def fit_sksfa(
    train: np.ndarray,
    test: np.ndarray,
    test_starts: np.ndarray,
    n_fit: int,
    figures: dict[str, float],
) -> dict[str, tuple[Callable[[np.ndarray], np.ndarray], np.ndarray, int]]:
    """Fit sklearn-sfa's HSFA on ``train``, add its fit rate and held-out slowness to
    ``figures``, and return its transform runs for :func:`per_frame_rates`."""
    if not hasattr(np, "product"):
        np.product = np.prod  # sklearn-sfa 0.1.6 calls np.product, removed in numpy 2
    try:
        from sksfa import HSFA as SkHSFA
    except ImportError:
        sys.exit("sklearn-sfa is not installed: pip install -e '.[bench]' (or make bench)")
    sk = SkHSFA(32, train.shape[1:], PAPER_LAYERS_SKSFA, noise_std=0.01)
    train_f = train.astype(np.float64) / 255
    fit_sk = timed(lambda: sk.fit(train_f))
    figures["sksfa_fit_fps"] = n_fit / fit_sk

    def sk_transform(batch: np.ndarray) -> np.ndarray:
        return sk.transform(batch.astype(np.float64) / 255)

    runs = {
        "sksfa_fps_b1": (sk_transform, test[:100], 1),
        "sksfa_fps_b256": (sk_transform, test, 256),
    }
    sk_out = torch.from_numpy(sk_transform(test))
    figures["sksfa_test_delta"] = delta_values(sk_out, test_starts).mean().item()
    return runs


def memory_figures(args: argparse.Namespace) -> dict[str, float]:
    """Fit ``--memory-frames`` frames in a fresh process (:func:`memory_run`); print and return
    its frames, peak memory and fit time."""
    cmd = [sys.executable, "-m", "experiments.bench_hsfa", "--_memory"]
    cmd += ["--memory-frames", str(args.memory_frames), "--env", args.env]
    if args.data is not None:
        cmd += ["--data", str(args.data)]
    print(f"\nfitting {args.memory_frames} frames in a fresh process for peak memory ...")
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    mem = json.loads(out.strip().splitlines()[-1])
    print(
        f"| fit of {mem['frames']} frames | {mem['seconds']:.0f} s | peak memory "
        f"{mem['peak_bytes'] / 2**30:.2f} GiB (target <= 4 GiB, uint8 frames included) |"
    )
    return {
        "memory_frames": mem["frames"],
        "memory_peak_gib": mem["peak_bytes"] / 2**30,
        "memory_fit_seconds": mem["seconds"],
    }


def report(f: dict[str, float], args: argparse.Namespace) -> None:
    """Print the figures as a markdown table, ratios against the reference beside them."""

    def ratio(a: str, b: str) -> str:
        return f"{f[a] / f[b]:.1f}x" if a in f and b in f else "-"

    def val(key: str, fmt: str = "{:.0f}") -> str:
        return fmt.format(f[key]) if key in f else "-"

    print(
        f"\nmachine: {cpu_model()}, "
        f"{torch.get_num_threads()} torch threads, torch {torch.__version__}"
    )
    print("\n| measure | torch_sfa | sklearn-sfa 0.1.6 | ratio | NatureCNN | ratio |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    print(
        f"| fit, frames/s | {val('torch_fit_fps')} | {val('sksfa_fit_fps')} | "
        f"{ratio('torch_fit_fps', 'sksfa_fit_fps')} | | |"
    )
    for b in ("b1", "b256"):
        print(
            f"| transform batch {b[1:]}, frames/s | {val('torch_fps_' + b)} | "
            f"{val('sksfa_fps_' + b)} | {ratio('torch_fps_' + b, 'sksfa_fps_' + b)} | "
            f"{val('cnn_fps_' + b)} | {ratio('torch_fps_' + b, 'cnn_fps_' + b)} |"
        )
    print(
        f"| held-out mean delta of 32 outputs | {val('torch_test_delta', '{:.4f}')} | "
        f"{val('sksfa_test_delta', '{:.4f}')} | {ratio('torch_test_delta', 'sksfa_test_delta')}"
        " | | |"
    )
    print(
        f"\nfit: {val('fit_gflops_nominal', '{:.1f}')} GFLOP/s of nominal dense Gram work vs "
        f"{val('matmul_gflops', '{:.1f}')} GFLOP/s float32 matmul here "
        f"({f['fit_gflops_nominal'] / f['matmul_gflops']:.0%}; above 100% is possible since "
        "only the upper triangle of each symmetric product is computed)"
    )
    if "ref_fps_b1" in f:
        print(f"\n| forward | this torch_sfa | reference ({args.reference}) | ratio |")
        print("| --- | ---: | ---: | ---: |")
        for b in ("b1", "b256"):
            print(
                f"| batch {b[1:]}, frames/s | {val('torch_fps_' + b)} | {val('ref_fps_' + b)} | "
                f"{f['torch_fps_' + b] / f['ref_fps_' + b]:.2f}x |"
            )


if __name__ == "__main__":
    run_command(main, "python -m experiments.bench_hsfa")
