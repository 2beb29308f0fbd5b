"""The paper's study as a graph of commands: data -> fits -> analyses; fits -> PPO -> evaluation.

    scale = SCALES["medium"]
    steps = plan(scale)                  # list[Step], each naming the steps it needs
    print(describe(scale, steps, cores=2))

A step is one command line (``python -m ...``) with the file that marks it done, the CPUs it
uses, its torch threads, whether a GPU speeds it up, and its expected duration on the project
machine from :data:`RATES` (experiments/study/rates.json). Each command line comes from
:mod:`experiments.study.commands`. :mod:`experiments.study.executor` runs the graph; this module
only plans.
"""

from __future__ import annotations

import fnmatch
import heapq
import json
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import partial
from importlib import resources
from pathlib import Path

from experiments.registry import (
    DATASET_FREE,
    EXTRACTORS,
    FITTED,
    LAYOUTS,
    PAPER_EXTRACTORS,
    PAPER_FRAMES,
    PAPER_TABLE,
    TASKS,
    run_name,
)
from experiments.study import commands

__all__ = [
    "RATES",
    "RATES_FILE",
    "RATES_MACHINE",
    "SCALES",
    "STARTUP_S",
    "Scale",
    "Step",
    "describe",
    "duration",
    "expected_length",
    "makespan",
    "plan",
    "select",
]

#: the study's throughput per second ("ppo_hsfa": environment steps of experiments.train,
#: "fit_pca": frames of experiments.fit_pca, ...), measured on one machine: the file names it,
#: when and how, and what each rate counts
RATES_FILE = "experiments/study/rates.json"  # as the package holds it
_MEASURED = json.loads(resources.files("experiments.study").joinpath("rates.json").read_text())
RATES: dict[str, float] = {name: float(rate) for name, rate in _MEASURED["rates"].items()}
#: where :data:`RATES` were measured, and when
RATES_MACHINE = f"{_MEASURED['machine']}, {_MEASURED['measured']}"
STARTUP_S = 5.0  # per command: imports, environment and model start-up
TRAIN_CPUS = 2  # experiments.train's default: 2 worker processes render (and compute features)


@dataclass(frozen=True)
class Scale:
    """How big a study is.

    Attributes:
        name: the ``--scale`` value.
        frames: random-walk frames of each layout's training set and of its test set.
        train_steps: PPO environment steps of each task.
        seeds: PPO seeds per (task, extractor).
        tasks: the tasks trained on (the layouts are theirs).
        episodes: evaluation episodes of each trained agent.
        data_dir: subfolder of data/, models/ and reports/ ("" for none); scales with the same
            frames share it, so their data and fits are made once.
        runs: the folder of the PPO runs.
        report: the markdown file the results table goes into.
        reduced: what makes it smaller than the paper, for the report ("" for the paper).
        analysed: layouts whose data, fits and analyses the study makes besides its tasks'
            (the representation analysis does not need PPO).
        extractors: the agents trained on every task (default the paper's four).
        section: the marked section of ``report`` that its table goes into.
        paper_rows: extractors whose rows the table shows even where the study trains none
            ("not run here" beside the paper's cells).
        representations: whether its report writes the analyses' representations section
            into ``report`` (False: another scale's report writes that section there; this
            one shows each task's layout's read-outs beside its results instead).
    """

    name: str
    frames: int
    train_steps: dict[str, int]
    seeds: tuple[int, ...]
    tasks: tuple[str, ...]
    episodes: int
    data_dir: str
    runs: Path
    report: Path
    reduced: str = ""
    analysed: tuple[str, ...] = ()
    extractors: tuple[str, ...] = PAPER_EXTRACTORS
    section: str = "results-table"
    paper_rows: tuple[str, ...] = ()
    representations: bool = True

    def path(self, kind: str, name: str) -> Path:
        return Path(kind) / self.data_dir / name if self.data_dir else Path(kind) / name

    @property
    def paper_length(self) -> bool:
        """Whether it trains every task for as many steps as the paper did."""
        return all(self.train_steps[t] == TASKS[t].paper_steps for t in self.tasks)

    @property
    def reported(self) -> tuple[str, ...]:
        """The extractors its report tables: ``paper_rows`` and then ``extractors``, so a
        study of some of them (``--extractors``) rewrites the table with every row."""
        return tuple(dict.fromkeys((*self.paper_rows, *self.extractors)))

    @property
    def layouts(self) -> tuple[str, ...]:
        """The tasks' layouts and the ``analysed`` ones, in registry order."""
        wanted = {TASKS[t].layout.name for t in self.tasks} | set(self.analysed)
        return tuple(name for name in LAYOUTS if name in wanted)


SCALES = {
    # minutes: checks that every kind of step runs, measures nothing
    "smoke": Scale(
        "smoke",
        1_000,
        {"StarMazeArm": 512},
        (0,),
        ("StarMazeArm",),
        1,
        "smoke",
        Path("runs/smoke"),
        Path("reports/smoke/results.md"),
        "smoke test: 1,000 frames, 512 PPO steps, 1 seed, StarMazeArm only",
    ),
    "small": Scale(
        "small",
        20_000,
        {task: 15_000 for task in TASKS},
        (0, 1),
        tuple(TASKS),
        20,
        "small",
        Path("runs/small"),
        Path("reports/small/results.md"),
        "20,000 frames, 15,000 PPO steps, 2 seeds",
    ),
    # the paper's data and fits, 3 seeds of 300,000 steps on the two StarMaze tasks
    "medium": Scale(
        "medium",
        PAPER_FRAMES,
        {"StarMazeArm": 300_000, "StarMazeRandom": 300_000},
        (0, 1, 2),
        ("StarMazeArm", "StarMazeRandom"),
        100,
        "",
        Path("runs/medium"),
        Path("docs/results.md"),
        "300,000 PPO steps (the paper: 1M on StarMazeArm, 2M on StarMazeRandom), 3 seeds "
        "(the paper: 5), the StarMaze tasks only",
        tuple(LAYOUTS),
    ),
    # slow features without a dataset, beside hSFA and NatureCNN: the medium scale's runs
    "online": Scale(
        "online",
        PAPER_FRAMES,
        {"StarMazeArm": 300_000},
        (0, 1),
        ("StarMazeArm",),
        100,
        "",
        Path("runs/medium"),
        Path("docs/results.md"),
        "300,000 PPO steps (the paper: 1M), 2 seeds (the paper: 5), StarMazeArm only",
        extractors=(*DATASET_FREE, "hsfa", "naturecnn"),
        section="online",
    ),
    # every task at the paper's length, on the fast path (hSFA, PCA); 3 seeds: about two days on
    # the project machine; the CNN cells with --extractors naturecnn,customcnn on a cluster
    "paper-fast": Scale(
        "paper-fast",
        PAPER_FRAMES,
        {name: task.paper_steps for name, task in TASKS.items()},
        (0, 1, 2),
        tuple(TASKS),
        100,
        "",
        Path("runs/paper_fast"),
        Path("docs/results.md"),
        "3 seeds (the paper: 5); hSFA and PCA, the paper's CNN rows its own",
        extractors=("hsfa", "pca"),
        section="paper-fast",
        paper_rows=PAPER_EXTRACTORS,
        representations=False,  # the medium scale's report writes them into docs/results.md
    ),
    # the paper: 80,000 frames; 1M steps on StarMazeArm, 2M on the others; 5 seeds
    "paper": Scale(
        "paper",
        PAPER_FRAMES,
        {name: task.paper_steps for name, task in TASKS.items()},
        (0, 1, 2, 3, 4),
        tuple(TASKS),
        100,
        "",
        Path("runs"),
        Path("docs/results.md"),
    ),
}


@dataclass
class Step:
    """One command of the study.

    Attributes:
        key: unique id ("train/StarMazeArm/hsfa/s0"); other steps name it in ``needs``.
        name: what it does, for the plan.
        args: the arguments after ``python -m``, or a function giving them when the step
            starts (for steps that depend on earlier results).
        output: the file whose existence marks the step done (None: always run).
        seconds: expected duration on the project machine.
        needs: keys of the steps that must finish first.
        cpus: CPU cores it keeps busy.
        threads: torch CPU threads it is given (``OMP_NUM_THREADS``; at most its cores).
        gpu: whether it runs faster on a GPU where the cluster has one.
        always: run even if ``output`` exists (the report).
        despite_failures: run even if a step it needs failed (the report, of what there is).
        finished: when given, decides instead of ``output``'s existence whether the step is
            done (a training run: whether its agent has the steps asked for).
        after: ``output`` counts only if it is newer than this file (an evaluation: than
            the agent it evaluated).
    """

    key: str
    name: str
    args: list[str] | Callable[[], list[str]]
    output: Path | None
    seconds: float
    needs: tuple[str, ...] = ()
    cpus: int = 1
    threads: int = 1
    gpu: bool = False
    always: bool = field(default=False)
    despite_failures: bool = False
    finished: Callable[[], bool] | None = None
    after: Path | None = None

    @property
    def done(self) -> bool:
        if self.always:
            return False
        if self.finished is not None:
            return self.finished()
        if self.output is None or not self.output.exists():
            return False
        if self.after is not None and self.after.exists():
            return self.output.stat().st_mtime >= self.after.stat().st_mtime
        return True

    @property
    def kind(self) -> str:
        return self.key.partition("/")[0]

    def module_args(self) -> list[str]:
        """The arguments after ``python -m``, resolved now."""
        return self.args() if callable(self.args) else list(self.args)


def expected_length(task: str, extractor: str) -> float:
    """The mean episode length an agent of ``extractor`` is expected to play on ``task``: the
    paper's for its cell, for agents the paper did not train that of their network (hSFA,
    NatureCNN)."""
    return PAPER_TABLE[EXTRACTORS[extractor].architecture][task][0]


def _trained(run: Path, n_steps: int) -> bool:
    """Whether the agent of ``run`` was trained for ``n_steps`` (a shorter run is continued)."""
    from experiments.runs.files import RunFiles

    return RunFiles(run).trained_steps() >= n_steps


def _collected(out: Path, env_id: str, frames: int, seed: int) -> bool:
    """Whether ``out`` holds this walk: its environment, seed and number of frames (a file of
    another walk is not taken for it; its collect step then refuses to replace it)."""
    import numpy as np

    if not out.is_file():
        return False
    try:
        with np.load(out) as data:
            recorded = (str(data["env_id"]), int(data["seed"]), len(data["episode_starts"]))
    except (OSError, ValueError, KeyError, EOFError):
        return False
    return recorded == (env_id, seed, frames)


def _best_run(runs_root: Path, task: str, extractor: str, seeds: Sequence[int]) -> Path:
    """The run of ``extractor`` on ``task`` with the shortest final mean episode length.

    Runs too short to have finished an episode have no such length; then the first seed's run
    is taken if it holds a model.
    """
    from experiments.runs.files import RunFiles, find_runs

    runs, _ = find_runs(runs_root)
    own = {run_name(task, extractor, seed) for seed in seeds}  # the study's runs, by name
    candidates = [r for r in runs if r.path.name in own]
    if candidates:
        return min(candidates, key=lambda r: r.final).path
    first = runs_root / run_name(task, extractor, seeds[0])
    if RunFiles(first).final.is_file():
        return first
    raise FileNotFoundError(f"no {extractor} run on {task} under {runs_root}")


def _best_agent_analyses(
    scale: Scale, extractor: str, rate: str, per_layer: bool
) -> Iterator[Step]:
    """For each layout with a task that trains ``extractor``: analyse its best agent's features.

    Which agent is best is known only once they are trained: each step's arguments are a
    function that finds it when the step starts (planning reads no results)."""
    from experiments.runs.files import analysis_summary

    if extractor not in scale.extractors:
        return
    title = EXTRACTORS[extractor].title
    for layout in scale.layouts:
        task = next((t for t in scale.tasks if TASKS[t].layout.name == layout), None)
        if task is None:  # no agent trained there
            continue
        out = scale.path("reports", f"{layout}_{extractor}")
        data = scale.path("data", LAYOUTS[layout].data_file("test"))

        def args(task: str = task, out: Path = out, data: Path = data) -> list[str]:
            best = _best_run(scale.runs, task, extractor, scale.seeds)
            return commands.analyze(
                extractor=extractor, model=best, data=data, out=out, per_layer=per_layer
            )

        yield Step(
            f"analyze/{layout}/{extractor}",
            f"analyze the best {title} agent of {task} on {layout}",
            args,
            analysis_summary(out),
            scale.frames / RATES[rate] + STARTUP_S,
            needs=(
                f"collect/{layout}/test",
                *(f"train/{task}/{extractor}/s{seed}" for seed in scale.seeds),
            ),
        )


def plan(scale: Scale, collect_workers: int = 1) -> list[Step]:
    """The steps of the study at ``scale``, each after the steps it needs."""
    steps = [*_collect_steps(scale, collect_workers), *_fit_steps(scale), *_analysis_steps(scale)]
    trainings = list(_training_steps(scale))
    steps += trainings
    # the features of the best agent of each trained layout: the online hSFA beside the
    # fitted one's, NatureCNN's as the paper shows them
    for extractor in (name for name, e in EXTRACTORS.items() if e.analyze_agent):
        network = EXTRACTORS[EXTRACTORS[extractor].architecture]
        rate = f"analyze_{network.name}"
        steps += _best_agent_analyses(scale, extractor, rate, network.analyze_per_layer)
    evaluations = [step.key for step in trainings if step.kind == "evaluate"]
    analyses = [step.key for step in steps if step.kind == "analyze"]
    steps.append(_report_step(scale, (*evaluations, *analyses)))
    return steps


def _collect_steps(scale: Scale, collect_workers: int) -> Iterator[Step]:
    """The random walks of each layout: a training and a test set."""
    collect_s = scale.frames / (RATES["collect"] * collect_workers) + STARTUP_S
    for layout in scale.layouts:
        for part, seed in (("train", 0), ("test", 1)):
            out = scale.path("data", LAYOUTS[layout].data_file(part))
            yield (
                Step(
                    f"collect/{layout}/{part}",
                    f"collect {scale.frames:,} {part} frames of {layout} (seed {seed})",
                    commands.collect(
                        env=LAYOUTS[layout].env_id,
                        steps=scale.frames,
                        seed=seed,
                        out=out,
                        workers=collect_workers,
                        progress=False,
                    ),
                    out,
                    collect_s,
                    cpus=collect_workers,
                    finished=partial(_collected, out, LAYOUTS[layout].env_id, scale.frames, seed),
                )
            )


def _fit_steps(scale: Scale) -> Iterator[Step]:
    """The fitted extractors on each layout's training set."""
    for layout in scale.layouts:
        train = scale.path("data", LAYOUTS[layout].data_file("train"))
        for extractor in (e for e in FITTED if e in scale.extractors):
            out = scale.path("models", LAYOUTS[layout].model_file(extractor))
            yield (
                Step(
                    f"fit/{layout}/{extractor}",
                    f"fit {extractor} on {layout}",
                    commands.fit(extractor=extractor, data=train, out=out),
                    out,
                    scale.frames / RATES[f"fit_{extractor}"] + STARTUP_S,
                    needs=(f"collect/{layout}/train",),
                    gpu=EXTRACTORS[extractor].fit_on_gpu,
                )
            )


def _analysis_steps(scale: Scale) -> Iterator[Step]:
    """The representation analysis of each fitted model on its layout's test set."""
    from experiments.runs.files import analysis_summary  # imports torch: not at import time

    for layout in scale.layouts:
        for extractor in (e for e in FITTED if e in scale.extractors):
            out = scale.path("reports", f"{layout}_{extractor}")
            yield (
                Step(
                    f"analyze/{layout}/{extractor}",
                    f"analyze {extractor} on {layout}",
                    commands.analyze(
                        extractor=extractor,
                        model=scale.path("models", LAYOUTS[layout].model_file(extractor)),
                        data=scale.path("data", LAYOUTS[layout].data_file("test")),
                        out=out,
                        per_layer=EXTRACTORS[extractor].analyze_per_layer,
                    ),
                    analysis_summary(out),
                    scale.frames / RATES[f"analyze_{extractor}"] + STARTUP_S,
                    needs=(f"fit/{layout}/{extractor}", f"collect/{layout}/test"),
                )
            )


def _training_steps(scale: Scale) -> Iterator[Step]:
    """Each run's training and its evaluation."""
    from experiments.runs.files import RunFiles  # imports torch: not at import time

    # seeds outermost: a study stopped part-way has every (task, extractor) cell at least once
    for task_name in scale.tasks:
        task, n_steps = TASKS[task_name], scale.train_steps[task_name]
        for seed in scale.seeds:
            for extractor in scale.extractors:
                fitted = EXTRACTORS[extractor].fitted
                run = scale.runs / run_name(task_name, extractor, seed)
                model = scale.path("models", task.layout.model_file(extractor)) if fitted else None
                args = commands.train(
                    env=task.env_id,
                    extractor=extractor,
                    steps=n_steps,
                    seed=seed,
                    run_dir=run,
                    model=model,
                    precompute_features=fitted,
                    resume=True,
                    progress=False,
                )
                # 1 where the training process only runs an MLP beside feature-computing
                # workers (the online hSFA computes its features and fits there too)
                threads = 1 if EXTRACTORS[extractor].mlp_policy else TRAIN_CPUS
                train_key = f"train/{task_name}/{extractor}/s{seed}"
                yield Step(
                    train_key,
                    f"train PPO + {extractor} on {task_name}, seed {seed}, {n_steps:,} steps",
                    args,
                    RunFiles(run).final,
                    n_steps / RATES[f"ppo_{extractor}"] + STARTUP_S,
                    needs=(f"fit/{task.layout.name}/{extractor}",) if fitted else (),
                    cpus=TRAIN_CPUS,
                    threads=threads,
                    gpu=EXTRACTORS[extractor].architecture not in FITTED,
                    finished=partial(_trained, run, n_steps),
                )
                yield _evaluation_step(scale, task_name, extractor, seed, train_key)


def _evaluation_step(scale: Scale, task: str, extractor: str, seed: int, train_key: str) -> Step:
    """The evaluation of the agent that ``train_key`` trains."""
    from experiments.runs.files import RunFiles  # imports torch: not at import time

    files = RunFiles(scale.runs / run_name(task, extractor, seed))
    return Step(
        f"evaluate/{task}/{extractor}/s{seed}",
        f"evaluate {task} {extractor} s{seed} over {scale.episodes} episodes",
        commands.evaluate(
            target=files.root,
            episodes=scale.episodes,
            random=False,
            overwrite=True,  # one older than the agent is rerun
            device="cpu",
        ),
        files.evaluation,
        scale.episodes * expected_length(task, extractor) / RATES["evaluate"] + STARTUP_S,
        cpus=TRAIN_CPUS,  # 16 environments in 2 worker processes
        needs=(train_key,),
        after=files.final,
    )


def _report_step(scale: Scale, needs: tuple[str, ...]) -> Step:
    """The results table and curves, written whatever failed before."""
    return Step(
        "report",
        f"write the results table and curves into {scale.report}",
        commands.report(
            runs=[scale.runs],
            out=scale.report,
            analyses=scale.path("reports", "") if scale.representations else None,
            readouts=None if scale.representations else scale.path("reports", ""),
            section=scale.section,
            extractors=scale.reported,
            tasks=scale.tasks,
            seeds=scale.seeds,
            min_steps=None if scale.paper_length else min(scale.train_steps.values()),
            paper_steps=scale.paper_length,
            paper_rows=scale.paper_rows or None,
        ),
        scale.report,
        STARTUP_S,
        needs=needs,
        always=True,
        despite_failures=True,
    )


def select(steps: Sequence[Step], patterns: Sequence[str]) -> list[Step]:
    """The steps whose key matches a glob of ``patterns``, and every step they need, in order.

    ``select(plan(scale), ["evaluate/StarMazeArm/*"])`` is StarMazeArm's trainings and
    evaluations with the collections and fits they need. Raises ValueError, listing the step
    kinds, for a pattern that matches no step.
    """
    by_key = {s.key: s for s in steps}
    wanted: set[str] = set()
    for pattern in patterns:
        matched = fnmatch.filter(by_key, pattern)
        if not matched:
            kinds = sorted({s.kind for s in steps})
            raise ValueError(
                f"no step matches {pattern!r}; keys look like 'train/StarMazeArm/hsfa/s0' "
                f"(kinds: {', '.join(kinds)}); --dry-run lists them"
            )
        wanted.update(matched)
    todo = list(wanted)
    while todo:
        for need in by_key[todo.pop()].needs:
            if need not in wanted and need in by_key:
                wanted.add(need)
                todo.append(need)
    return [s for s in steps if s.key in wanted]


def makespan(steps: Sequence[Step], cores: int) -> float:
    """Expected wall time of ``steps`` on ``cores`` CPUs, dependencies and CPU needs respected.

    A list schedule: each step starts as soon as the steps it needs are done and enough cores
    are free, in plan order. Done steps take no time; a step needing more cores than there are
    takes them all. Estimates assume each core is as fast as the project machine's.
    """
    if cores < 1:
        raise ValueError(f"cores must be positive, got {cores}")
    todo = [s for s in steps if not s.done]
    keys = {s.key for s in todo}
    finish: dict[str, float] = {}
    running: list[tuple[float, int]] = []  # (end time, cores)
    free, now = cores, 0.0
    pending = list(todo)
    while pending:
        ready = [s for s in pending if all(n not in keys or n in finish for n in s.needs)]
        started = False
        for step in ready:
            need = min(step.cpus, cores)
            earliest = max((finish[n] for n in step.needs if n in finish), default=0.0)
            if need <= free and earliest <= now:
                free -= need
                finish[step.key] = now + step.seconds
                heapq.heappush(running, (finish[step.key], need))
                pending.remove(step)
                started = True
        if started:
            continue
        if not running:  # only a cycle or unknown dependency could leave this
            raise ValueError(f"steps wait on each other: {[s.key for s in pending]}")
        now, released = heapq.heappop(running)
        free += released
    return max(finish.values(), default=0.0)


def duration(seconds: float) -> str:
    """ "45 s", "12 min", "4.7 h", "4.7 days"."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    if seconds < 48 * 3600:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def describe(scale: Scale, steps: Sequence[Step], cores: Sequence[int] = (2,)) -> str:
    """The plan as text: every step with its estimate, and the time still to run on ``cores``."""
    todo = [s for s in steps if not s.done]
    lines = [
        f"reproduce at {scale.name} scale: {scale.frames:,} training and test frames per layout, "
        f"PPO {len(scale.seeds)} seed(s) x {len(scale.extractors)} extractors x "
        f"{len(scale.tasks)} task(s) ({', '.join(scale.tasks)})",
        f"{len(steps)} steps, {len(steps) - len(todo)} already done; "
        f"estimates from {RATES_FILE} (measured on {RATES_MACHINE}):",
    ]
    for i, step in enumerate(steps, 1):
        state = "done" if step.done else duration(step.seconds)
        lines.append(f"  {i:3d}. {step.key:<40} {step.name:<72} {state:>9}")
    for n in cores:
        lines.append(f"expected time on {n} cores: {duration(makespan(steps, n))}")
    return "\n".join(lines)
