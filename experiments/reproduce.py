"""The whole study by one command: data, fits, representation analysis, PPO runs, report.

    python -m experiments.reproduce --scale small     # planned at 34 minutes on a 2-core CPU
    python -m experiments.reproduce --scale paper     # the paper's size: days on a CPU
    python -m experiments.reproduce --scale small --dry-run   # only print the plan

Prints what it will run and how long each step should take, then runs the steps one after
another. A step whose output exists is skipped, and training resumes from its checkpoint, so
an interrupted study continues where it stopped. The paper scale writes to ``data/``,
``models/``, ``runs/``, ``reports/`` and ``docs/results.md`` (the names ``make starmaze``
uses too); the small scale keeps everything under ``small/`` subfolders of those and its report
in ``reports/small/results.md``.

Time estimates come from rates measured on the project machine (2 cores, no GPU;
:data:`RATES`); a faster machine takes proportionally less.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from experiments.analyze import LAYOUT_ENVS
from experiments.report import TASKS

__all__ = ["RATES", "SCALES", "Scale", "Step", "plan", "main"]

# Throughput on the project machine (2-core Intel Xeon VM, no GPU), per second, rounded down,
# since the machine's speed drifts. Frames, fits and analyses: from the step times of
# `make reproduce-small` (2026-12-15: 20,000 frames) less STARTUP_S each, averaged over layouts;
# frames with envs.collect's one worker and the time to write the file, analyses with their
# figures. PPO: environment steps of experiments.train with its default rollout (16
# environments x 8 steps in 2 workers): hSFA (--precompute-features) and NatureCNN from
# `make bench-ppo` and `make starmaze` (1,035 and 279 steps/s in the benchmark, 854 for hSFA
# over a whole 1,000,000-step run); PCA and CustomCNN are still the one-environment rates of
# `make reproduce-small`, so their estimates run long. WallGap and FourColoredRooms render
# slower than StarMaze.
RATES = {
    "collect": 2000.0,
    "fit_hsfa": 650.0,
    "fit_pca": 800.0,
    "analyze_hsfa": 480.0,  # with --per-layer: 152 to 174 s for 80,000 frames (2026-12-15)
    "analyze_pca": 3500.0,
    "analyze_naturecnn": 2000.0,
    "ppo_hsfa": 800.0,
    "ppo_pca": 450.0,
    "ppo_naturecnn": 250.0,
    "ppo_customcnn": 250.0,
}
TASK_LAYOUT = {
    "StarMazeArm": "starmaze",
    "StarMazeRandom": "starmaze",
    "WallGap": "wallgap",
    "FourColoredRooms": "fourcoloredrooms",
}
AGENTS = ("hsfa", "naturecnn", "customcnn", "pca")
FITTED = ("hsfa", "pca")
STARTUP_S = 5.0  # per command: imports, environment and model start-up


@dataclass(frozen=True)
class Scale:
    """How big a study is.

    Attributes:
        frames: random-walk frames of each layout's training set and of its test set.
        train_steps: PPO environment steps per task.
        seeds: PPO seeds per (task, extractor).
        subdir: subfolder of data/, models/, runs/, reports/ ("" for none).
        report: the markdown file the results table goes into.
    """

    name: str
    frames: int
    train_steps: dict[str, int]
    seeds: tuple[int, ...]
    subdir: str
    report: Path

    def path(self, kind: str, name: str) -> Path:
        return Path(kind) / self.subdir / name if self.subdir else Path(kind) / name


SCALES = {
    # the paper: 80,000 frames; 1M steps on StarMazeArm, 2M on the others; 5 seeds
    "paper": Scale(
        "paper",
        80_000,
        {task: 1_000_000 if task == "StarMazeArm" else 2_000_000 for task in TASKS},
        (0, 1, 2, 3, 4),
        "",
        Path("docs/results.md"),
    ),
    # minutes: checks that every step of the pipeline runs, measures nothing
    "smoke": Scale(
        "smoke",
        1_000,
        {task: 512 for task in TASKS},
        (0,),
        "smoke",
        Path("reports/smoke/results.md"),
    ),
    "small": Scale(
        "small",
        20_000,
        {task: 15_000 for task in TASKS},
        (0, 1),
        "small",
        Path("reports/small/results.md"),
    ),
}


@dataclass
class Step:
    """One command of the study.

    Attributes:
        name: what it does, for the plan.
        command: the argv, or a function giving it when the step starts (for steps that
            depend on earlier results).
        output: the file whose existence marks the step done (None: always run).
        seconds: estimated duration.
    """

    name: str
    command: list[str] | Callable[[], list[str]]
    output: Path | None
    seconds: float
    always: bool = field(default=False)

    @property
    def done(self) -> bool:
        return not self.always and self.output is not None and self.output.exists()

    def argv(self) -> list[str]:
        return self.command() if callable(self.command) else self.command


def _best_run(runs_root: Path, task: str, extractor: str, seeds: Sequence[int]) -> Path:
    """The run of ``extractor`` on ``task`` with the shortest final mean episode length.

    Runs too short to have finished an episode have no such length; then the first seed's run
    is taken if it holds a model.
    """
    from experiments.report import find_runs

    runs, _ = find_runs(runs_root)
    candidates = [r for r in runs if r.env == task and r.extractor == extractor]
    if candidates:
        return min(candidates, key=lambda r: r.final).path
    first = runs_root / f"{task}_{extractor}_s{seeds[0]}"
    if (first / "model.zip").is_file():
        return first
    raise FileNotFoundError(f"no {extractor} run on {task} under {runs_root}")


def plan(scale: Scale, python: str = sys.executable, workers: int = 1) -> list[Step]:
    """The steps of the study at ``scale``, in order."""
    py = [python, "-m"]
    steps: list[Step] = []
    collect_s = scale.frames / (RATES["collect"] * workers) + STARTUP_S
    for layout, env_id in LAYOUT_ENVS.items():
        for part, seed in (("train", 0), ("test", 1)):
            out = scale.path("data", f"{layout}_{part}.npz")
            steps.append(
                Step(
                    f"collect {scale.frames:,} {part} frames of {layout} (seed {seed})",
                    [*py, "envs.collect", "--env", env_id, "--steps", str(scale.frames),
                     "--seed", str(seed), "--out", str(out), "--workers", str(workers)],
                    out,
                    collect_s,
                )
            )  # fmt: skip
    for layout in LAYOUT_ENVS:
        train = scale.path("data", f"{layout}_train.npz")
        for extractor in FITTED:
            out = scale.path("models", f"{layout}_{extractor}.pt")
            steps.append(
                Step(
                    f"fit {extractor} on {layout}",
                    [*py, f"experiments.fit_{extractor}", "--data", str(train), "--out", str(out)],
                    out,
                    scale.frames / RATES[f"fit_{extractor}"] + STARTUP_S,
                )
            )
    for layout in LAYOUT_ENVS:
        for extractor in FITTED:
            out = scale.path("reports", f"{layout}_{extractor}")
            steps.append(
                Step(
                    f"analyze {extractor} on {layout}",
                    [*py, "experiments.analyze", "--extractor", extractor,
                     "--model", str(scale.path("models", f"{layout}_{extractor}.pt")),
                     "--data", str(scale.path("data", f"{layout}_test.npz")), "--out", str(out),
                     *(["--per-layer"] if extractor == "hsfa" else [])],
                    out / "summary.json",
                    scale.frames / RATES[f"analyze_{extractor}"] + STARTUP_S,
                )
            )  # fmt: skip
    for task in TASKS:
        layout = TASK_LAYOUT[task]
        for extractor in AGENTS:
            for seed in scale.seeds:
                run = scale.path("runs", f"{task}_{extractor}_s{seed}")
                argv = [*py, "experiments.train", "--env", f"MiniWorld-{task}-v0",
                        "--extractor", extractor, "--steps", str(scale.train_steps[task]),
                        "--seed", str(seed), "--run-dir", str(run), "--resume"]  # fmt: skip
                if extractor in FITTED:
                    model = scale.path("models", f"{layout}_{extractor}.pt")
                    argv += ["--model", str(model), "--precompute-features"]
                steps.append(
                    Step(
                        f"train PPO + {extractor} on {task}, seed {seed}, "
                        f"{scale.train_steps[task]:,} steps",
                        argv,
                        run / "model.zip",
                        scale.train_steps[task] / RATES[f"ppo_{extractor}"] + STARTUP_S,
                    )
                )
    runs_root = scale.path("runs", "")
    for layout in LAYOUT_ENVS:
        task = next(t for t in TASKS if TASK_LAYOUT[t] == layout)
        out = scale.path("reports", f"{layout}_naturecnn")
        data = scale.path("data", f"{layout}_test.npz")

        def argv(task: str = task, out: Path = out, data: Path = data) -> list[str]:
            best = _best_run(runs_root, task, "naturecnn", scale.seeds)
            return [*py, "experiments.analyze", "--extractor", "naturecnn", "--model",
                    str(best), "--data", str(data), "--out", str(out)]  # fmt: skip

        steps.append(
            Step(
                f"analyze the best NatureCNN agent of {task} on {layout}",
                argv,
                out / "summary.json",
                scale.frames / RATES["analyze_naturecnn"] + STARTUP_S,
            )
        )
    steps.append(
        Step(
            f"write the results table and curves into {scale.report}",
            [*py, "experiments.report", str(runs_root), "--out", str(scale.report),
             "--analyses", str(scale.path("reports", ""))],
            scale.report,
            STARTUP_S,
            always=True,
        )
    )  # fmt: skip
    return steps


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    if seconds < 48 * 3600:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def describe(scale: Scale, steps: Sequence[Step]) -> str:
    """The plan as text: every step with its estimate, and the total still to run."""
    todo = [s for s in steps if not s.done]
    lines = [
        f"reproduce at {scale.name} scale: {scale.frames:,} training and test frames per layout, "
        f"PPO {len(scale.seeds)} seed(s) x {len(AGENTS)} extractors x {len(TASKS)} tasks",
        f"{len(steps)} steps, {len(steps) - len(todo)} already done; estimates for a 2-core CPU:",
    ]
    for i, step in enumerate(steps, 1):
        state = "done" if step.done else _duration(step.seconds)
        lines.append(f"  {i:3d}. {step.name:<70} {state:>9}")
    lines.append(f"expected time: {_duration(sum(s.seconds for s in todo))}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.reproduce",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--scale", choices=SCALES, default="small")
    parser.add_argument("--dry-run", action="store_true", help="print the plan and stop")
    parser.add_argument("--workers", type=int, default=1, help="processes for data collection")
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    scale = SCALES[args.scale]
    steps = plan(scale, workers=args.workers)
    print(describe(scale, steps), flush=True)
    if args.dry_run:
        return
    began = time.perf_counter()
    for i, step in enumerate(steps, 1):
        if step.done:
            continue
        command = step.argv()
        print(f"\n[{i}/{len(steps)}] {step.name}\n$ {shlex.join(command)}", flush=True)
        started = time.perf_counter()
        result = subprocess.run(command)
        if result.returncode != 0:
            sys.exit(f"step {i} failed (exit {result.returncode}): {shlex.join(command)}")
        print(f"[{i}/{len(steps)}] took {_duration(time.perf_counter() - started)}", flush=True)
    print(f"\nstudy done in {_duration(time.perf_counter() - began)}; results: {scale.report}")


if __name__ == "__main__":
    main(sys.argv[1:])
