"""Did a training run learn, and if not, why not: curves, behaviour and features of one run.

    python -m experiments.diagnose runs/StarMazeArm_hsfa_s0
    python -m experiments.diagnose runs/StarMazeArm_hsfa_s0 --episodes 0   # the curves only

Prints the run's verdict (its task's thresholds: experiments.registry.Task), its training
curves from curve.json (policy entropy, explained variance, value loss, approx KL, clip
fraction, rewarded episodes, the share of features at the clip bound, the action shares), then
plays its saved agent (model.zip) for --episodes episodes: the action shares, the share of
forward steps that hit a wall, the cells it spends its time in, and, for hSFA, the share of its
features at the clip bound on those frames beside the share on the fit data (--data). Draws
the curves and the visited positions into RUN/diagnosis.png (--plot elsewhere, --no-plot none).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from experiments.analysis.diagnosis import clip_share, play, training_summary, visited_cells
from experiments.cli.interrupts import run_command
from experiments.cli.options import non_negative_int, output_file, random_seed
from experiments.registry import TASKS, layout_of, short_name
from experiments.runs.files import RunFiles, claim_run, load_run_agent

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.diagnose",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("run", metavar="RUN", type=Path, help="a run directory")
    parser.add_argument(
        "--episodes", type=non_negative_int, default=10, help="agent episodes (default 10)"
    )
    parser.add_argument("--seed", type=random_seed, default=1000, help="of the episodes")
    parser.add_argument(
        "--data",
        type=Path,
        default=None,
        help="the hSFA's fit data, for its saturation there (default data/<layout>_train.npz)",
    )
    parser.add_argument(
        "--plot", type=output_file, default=None, help="an image file; default RUN/diagnosis.png"
    )
    parser.add_argument("--no-plot", action="store_true")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --plot file")
    return parser


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = build_parser()
    args = parser.parse_args(argv)
    run = RunFiles(args.run)
    if args.data is not None and not args.data.is_file():
        parser.error(f"--data {args.data}: no such file (an envs.collect .npz)")
    if args.plot is not None and args.plot.suffix.lower() not in (".png", ".svg", ".pdf"):
        parser.error(f"--plot {args.plot}: name a .png, .svg or .pdf file")
    if args.plot is not None and args.plot.exists() and not args.overwrite:
        parser.error(f"--plot {args.plot} exists: pass --overwrite to replace it")
    holder = claim_run(run.root).holder()
    if holder is not None and not run.curve.is_file():
        parser.error(
            f"{args.run} is still training (pid {holder.get('pid', '?')} on "
            f"{holder.get('host', '?')}): diagnose it when it ends, or evaluate its latest "
            f"checkpoint with python -m experiments.evaluate {args.run} --checkpoint"
        )
    if not run.settings.is_file():
        parser.error(f"{args.run} holds no run.json: name a run folder of experiments.train")
    try:
        settings, curve = run.read_settings(), run.read_curve()
    except ValueError as err:
        parser.error(f"{args.run} is not a finished training run: {err}")
    task = TASKS.get(short_name(settings["env"]))
    final = curve["values"][-1] if curve["values"] else None
    steps = curve.get("trained_steps") or (curve["steps"][-1] if curve["steps"] else 0)
    n_envs = int(settings.get("n_envs") or 1)
    if final is None:  # no episode has ended: nothing to judge by
        verdict = "too short"
    else:
        verdict = task.verdict(final, steps, n_envs) if task else "unknown"
    print(
        f"{run.root}: {short_name(settings['env'])}, {settings['extractor']}, seed "
        f"{settings['seed']}, {settings.get('rollout', '')}, {curve['trained_steps']:,} steps"
    )
    limits = (
        f" (learned <= {task.learned_at:g}, collapsed >= {task.collapsed_at:g})" if task else ""
    )
    if final is None:
        print(f"no training episode ended in its {steps:,} steps: too short to tell")
    else:
        print(f"final training mean episode length {final:,.1f}: {verdict}{limits}")
    _print_curves(curve)
    report: dict[str, Any] = {"final": final, "verdict": verdict}
    playback = None
    if args.episodes:
        try:
            agent = load_run_agent(run.final, settings, device="cpu")
        except (FileNotFoundError, ValueError) as err:
            parser.error(f"cannot play the run's agent ({err}); pass --episodes 0")
        playback = play(agent, settings["env"], args.episodes, args.seed)
        report["agent"] = _print_playback(playback, args)
        try:
            report["features"] = _print_features(run, settings, playback, args.data)
        except ValueError as err:  # a feature model that is not the run's
            parser.error(str(err))
    if not args.no_plot:
        path = args.plot or run.root / "diagnosis.png"
        try:
            _plot(curve, playback, settings["env"], path)
        except OSError as err:
            parser.error(
                f"cannot write the plot {path} ({err}); pass --plot elsewhere or --no-plot"
            )
        print(f"plot: {path}")
    if verdict not in ("learned", "too short") and task is not None:
        print(_advice(run, verdict))
    return report


def _print_curves(curve: dict[str, Any]) -> None:
    rows = training_summary(curve)
    if not rows:
        print("  (this run's curve.json keeps no diagnostics: it was trained before they were)")
        return
    print(f"  {'curve':<28}{'start':>10}{'min':>10}{'max':>10}{'end':>10}")
    for title, *values in rows:
        print(f"  {title:<28}" + "".join(f"{v:10.3g}" for v in values))


def _print_playback(playback: Any, args: argparse.Namespace) -> dict[str, Any]:
    from envs.base import ACTION_NAMES

    shares = playback.action_shares(len(ACTION_NAMES))
    lengths = playback.lengths
    print(
        f"agent over {len(lengths)} episodes (seed {args.seed}, sampled actions): mean "
        f"{lengths.mean():,.1f}, min {lengths.min()}, max {lengths.max()}"
    )
    actions = ", ".join(f"{n} {s:.1%}" for n, s in zip(ACTION_NAMES, shares, strict=True))
    blocked = playback.blocked_share()
    print(f"  actions: {actions}; forward steps into a wall {blocked:.1%}")
    cells = visited_cells(playback.positions)
    where = ", ".join(f"({x:g}, {z:g}) {share:.0%}" for (x, z), share in cells)
    print(f"  most visited 1 x 1 cells, by (x, z) corner: {where}")
    return {
        "mean": float(lengths.mean()),
        "actions": dict(zip(ACTION_NAMES, shares.round(4).tolist(), strict=True)),
        "blocked": blocked,
        "cells": cells,
    }


def _print_features(
    run: RunFiles, settings: dict[str, Any], playback: Any, data: Path | None
) -> dict[str, float] | None:
    """The hSFA's clip-bound share on the agent's frames and on its fit data."""
    if not (settings["extractor"].startswith("hsfa") and run.feature_model.is_file()):
        return None
    from envs.dataset import read_dataset
    from torch_sfa import HSFA

    model = HSFA.load(run.checked_feature_model())
    agent = clip_share(model, playback.frames)
    result = {"agent_frames": float(agent.mean())}
    layout = layout_of(settings["env"])
    data = data or (Path("data") / layout.data_file("train") if layout else None)
    fit = None
    if data is not None and data.is_file():
        frames = read_dataset(data, fields=("observations",)).observations
        fit = clip_share(model, frames[:: max(1, len(frames) // 4000)])
        result["fit_data"] = float(fit.mean())
    beside = f", fit data {fit.mean():.1%} ({data})" if fit is not None else ""
    print(
        f"features at the clip bound (+-{model.clip:g}): agent's frames {agent.mean():.1%}{beside}"
    )
    worst = np.argsort(agent)[::-1][:5]
    print("  most saturated on the agent's frames: " + ", ".join(
        f"feature {i} {agent[i]:.0%}" for i in worst
    ))  # fmt: skip
    return result


def _advice(run: RunFiles, verdict: str) -> str:
    return (
        f"this run {verdict}: compare its curves with a learned seed's "
        f"(python -m experiments.diagnose RUN), and see docs/reliability.md for the settings "
        "that make every seed learn"
    )


def _plot(curve: dict[str, Any], playback: Any, env_id: str, path: Path) -> None:
    from experiments.reporting.figures import plot_diagnosis

    plot_diagnosis(curve, playback, env_id, path)


if __name__ == "__main__":
    run_command(main, "python -m experiments.diagnose")
