"""The report's markdown, from records already read: no function here reads or writes a file.

    lines = results_table(runs)                       # the paper's table for some runs
    text = replace_section(text, "results-table", results_section(runs, ...))

``python -m experiments.report`` (the command line) finds the runs, reads the records that
other commands write (:mod:`experiments.reporting.records`: evaluations, analysis summaries,
study records), draws the plots (:mod:`experiments.reporting.figures`) and copies the images;
the functions here turn what it read into markdown lines or sections, and
:func:`replace_section` splices a section into a document's text.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from experiments.registry import (
    EXTRACTORS,
    LAYOUTS,
    PAPER_EXTRACTORS,
    PAPER_TABLE,
    TASKS,
    extractor_title,
    layout_of,
    layout_title,
)
from experiments.reporting.records import (
    AnalysisSummary,
    AtLimit,
    Evaluation,
    FinetuneComparison,
    LayerReadout,
    RoomReadout,
    StudyRecord,
)
from experiments.reporting.seed_statistics import improvement_table, iqm_text
from experiments.runs.files import DEFAULT_ROLLOUT, EPISODE_SCHEME, TAG, Run
from experiments.study.plan import SCALES
from torch_sfa.finetune import HELD_OUT

__all__ = [
    "Analysis",
    "RunFacts",
    "agent_name",
    "distinct_seeds",
    "limit_episodes_lines",
    "paper_section",
    "readouts_lines",
    "replace_section",
    "representations_section",
    "finetune_section",
    "results_section",
    "results_table",
    "runs_table",
    "seeds_note",
    "statistics_lines",
    "study_note",
]


@dataclass(frozen=True)
class RunFacts:
    """What the runs table shows of a run besides its curve, as the command line found it.

    Attributes:
        evaluation: its evaluation.json (None: not evaluated; a str: the name of a damaged one).
        of_checkpoint: the evaluation is of a checkpoint taken while the run trained on.
        rewarded: training episodes that found the target, from curve.json (None: not kept).
        in_training: a training holds the run now.
    """

    evaluation: Evaluation | str | None = None
    of_checkpoint: bool = False
    rewarded: float | None = None
    in_training: bool = False


@dataclass(frozen=True)
class Analysis:
    """One ``experiments.analyze`` output folder, its summary, and where its feature maps
    were copied for the document (None: it has none)."""

    folder: Path
    summary: AnalysisSummary
    image: Path | None = None


REFERENCE_ROWS = (("random", "Random"), ("optimal", "Optimal"))


def agent_name(agent: str) -> str:
    """ "hsfa" -> "hSFA"; "hsfa, paper-exact" -> "hSFA, paper-exact"."""
    extractor, _, rollout = agent.partition(", ")
    name = extractor_title(extractor)
    return f"{name}, {rollout}" if rollout else name


def group(runs: Iterable[Run]) -> dict[tuple[str, str], list[Run]]:
    groups: dict[tuple[str, str], list[Run]] = {}
    for run in runs:
        groups.setdefault((run.env, run.agent), []).append(run)
    for members in groups.values():
        members.sort(key=lambda r: r.seed)
    return groups


def distinct_seeds(runs: Iterable[Run]) -> tuple[list[Run], list[str]]:
    """``runs`` with one run per (task, agent, seed), the first met, and a line naming each
    run left out: two runs of one seed are one seed twice, not two seeds."""
    kept: dict[tuple[str, str, int], Run] = {}
    repeated = []
    for run in runs:
        first = kept.setdefault((run.env, run.agent, run.seed), run)
        if first is not run:
            repeated.append(
                f"{run.path}: {run.env} {agent_name(run.agent)} seed {run.seed} again (counted "
                f"once, as {first.path}); give it another --seed, or report the folders apart"
            )
    return list(kept.values()), repeated


def task_columns(runs: Sequence[Run]) -> list[str]:
    """The tasks that runs were trained on, in the paper's order, then any others."""
    envs = {r.env for r in runs}
    return [*(t for t in TASKS if t in envs), *sorted(envs - set(TASKS))]


def agent_rows(runs: Sequence[Run], extra: Sequence[str] = ()) -> list[str]:
    """The rows (the runs' agents and ``extra``): extractors in the paper's order, each
    default rollout before the others."""

    def order(agent: str) -> tuple[int, str, str]:
        extractor, _, rollout = agent.partition(", ")
        names = list(EXTRACTORS)
        rank = names.index(extractor) if extractor in names else len(names)
        return rank, extractor, rollout

    return sorted({r.agent for r in runs} | set(extra), key=order)


def _cell(mean: float, low: float | None, high: float | None, bold: bool = False) -> str:
    text = f"**{mean:.0f}**" if bold else f"{mean:.0f}"
    return text if low is None else f"{text} ({low:.0f}, {high:.0f})"


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def results_table(
    runs: Sequence[Run], paper_rows: Sequence[str] = (), tasks: Sequence[str] = ()
) -> list[str]:
    """The paper's table for ``runs``: final mean episode length, mean (min, max) over seeds.

    Each task's column is followed by the paper's cell for the same agent. The lowest mean
    of each column among the agents is bold, as in the paper. The random and optimal rows are
    the paper's (:data:`PAPER_TABLE`); each of ``paper_rows`` (extractors) without runs gets
    a row too, "not run here" beside the paper's cells. Each of ``tasks`` (the paper's) gets
    a column even before a run of it has finished: "not run yet" where an agent has none.
    """
    groups = group(runs)
    ran = task_columns(runs)
    columns = [t for t in TASKS if t in ran or t in tasks] + [e for e in ran if e not in TASKS]
    finals = {key: np.array([r.final for r in members]) for key, members in groups.items()}
    trained = {
        key: [(int(r.steps[-1]), r.n_envs) for r in members] for key, members in groups.items()
    }
    short = {key: _too_short(key[0], v, trained[key]) for key, v in finals.items()}
    best = {  # a cell of runs too short to tell is never the best
        env: min(
            (v.mean() for k, v in finals.items() if k[0] == env and not short[k]), default=None
        )
        for env in columns
    }
    rows = []
    missing = [agent for agent in paper_rows if agent not in {r.agent for r in runs}]
    for agent in agent_rows(runs, missing):
        row = [agent_name(agent)]
        for env in columns:
            v = finals.get((env, agent))
            if v is None:
                row.append(
                    "not run here" if agent in missing else "not run yet" if env in tasks else "–"
                )
            elif len(v) == 1:  # no spread to show
                note = ", too short to tell" if short[(env, agent)] else ""
                row.append(_cell(v[0], None, None, v[0] == best[env]) + f" (1 seed{note})")
            else:
                cell = _cell(v.mean(), v.min(), v.max(), v.mean() == best[env])
                learned = _learned(env, v, trained[(env, agent)])
                row.append(f"{cell}; median {np.median(v):.0f}; {iqm_text(v)}" + learned)
            if env in TASKS:
                paper = PAPER_TABLE.get(agent, {}).get(env)  # rows with a rollout label: none
                row.append("–" if paper is None else _cell(*paper))
        rows.append(row)
    for key, label in REFERENCE_ROWS:
        row = [f"{label} (paper)"]
        for env in columns:
            cell = _cell(*PAPER_TABLE[key][env]) if env in PAPER_TABLE[key] else "–"
            row += ["–", cell] if env in TASKS else [cell]
        rows.append(row)
    header = ["agent"]
    for env in columns:
        header += [env, f"{env}, paper"] if env in TASKS else [env]
    return markdown_table(header, rows)


def _too_short(env: str, finals: np.ndarray, trained: Sequence[tuple[int, int]]) -> bool:
    """Whether every run of a cell is too short to tell (its task's verdict)."""
    task = TASKS.get(env)
    return task is not None and all(
        task.verdict(v, *steps) == "too short" for v, steps in zip(finals, trained, strict=True)
    )


def _learned(env: str, finals: np.ndarray, trained: Sequence[tuple[int, int]]) -> str:
    """ "; 2 of 3 learned" by the task's threshold (experiments.registry.Task), with the runs
    too short to tell named, or ""."""
    task = TASKS.get(env)
    if task is None:
        return ""
    verdicts = [task.verdict(v, *steps) for v, steps in zip(finals, trained, strict=True)]
    short = verdicts.count("too short")
    note = f" ({short} too short to tell)" if short else ""
    return f"; {verdicts.count('learned')} of {len(finals)} learned{note}"


def seeds_note(runs: Sequence[Run]) -> str:
    """ "3 seeds x 300,032 steps" per (task, agent) cell, "1 to 3 seeds x ..." where cells of
    the same steps have different seed counts, one part per step count; step counts within
    1 % of each other (runs stopped and resumed mid-rollout end a few steps later) are one
    part, "300,032 to 300,064 steps"."""
    cells = sorted(
        (int(np.median(steps)), len(steps), min(steps), max(steps))
        for steps in ([int(r.steps[-1]) for r in members] for members in group(runs).values())
    )
    parts: list[list[tuple[int, int, int, int]]] = []
    for cell in cells:
        if parts and cell[0] <= parts[-1][0][0] * 1.01:
            parts[-1].append(cell)
        else:
            parts.append([cell])

    def describe(part: list[tuple[int, int, int, int]]) -> str:
        low, high = min(c[1] for c in part), max(c[1] for c in part)
        seeds = f"{low} to {high} seeds" if low < high else f"{low} seed{'s' if low > 1 else ''}"
        first, last = min(c[2] for c in part), max(c[3] for c in part)
        return f"{seeds} x {first:,}" + (f" to {last:,}" if last > first else "") + " steps"

    return "; ".join(describe(part) for part in parts)


def study_note(
    records: Sequence[StudyRecord | ValueError], section: str | None = None
) -> list[str]:
    """What ``experiments.reproduce`` recorded of the studies of a runs folder (its
    ``study-<scale>.json`` files, each read or the error that reading it raised), if any; with
    ``section``, only of the scales whose table goes there (two scales may share a runs
    folder, each with its own table)."""
    lines = []
    for saved in records:
        if isinstance(saved, ValueError):
            lines.append(f"(unreadable {saved})")  # the error names the file
            continue
        scale = SCALES.get(saved.scale)
        if section is not None and scale is not None and scale.section != section:
            continue
        sessions = saved.sessions
        ok = sum(s.status == "ok" for s in saved.steps.values())
        cpus = sorted({s.cpus for s in sessions})
        name = "?" if saved.scale is None else saved.scale
        lines.append(
            f"Made by `python -m experiments.reproduce --scale {name}`: "
            f"{ok} steps finished, in {_hours(saved.wall_s)} of wall time over {len(sessions)} "
            f"session{'s' if len(sessions) > 1 else ''} with {'/'.join(map(str, cpus))} Ray CPUs "
            "(`--cpus`, which may exceed the machine's cores; time spent before the steps were "
            "run through experiments.reproduce, or on runs made by hand, is not counted)."
        )
        if saved.reduced:
            lines.append(f"Reduced from the paper's study: {saved.reduced}.")
    return lines


def _hours(seconds: float) -> str:
    return f"{seconds / 60:.0f} min" if seconds < 5400 else f"{seconds / 3600:.1f} h"


def paper_table() -> list[str]:
    """The paper's whole table, for comparison."""
    rows = [
        [extractor_title(agent) if agent in EXTRACTORS else agent.capitalize()]
        + [_cell(*PAPER_TABLE[agent][env]) for env in TASKS]
        for agent in (*PAPER_EXTRACTORS, *(key for key, _ in REFERENCE_ROWS))
    ]
    return markdown_table(["agent", *TASKS], rows)


#: the marked section that holds the paper's whole table, once per file the report writes
PAPER_SECTION = "paper-table"


def paper_section() -> str:
    """The paper's whole table as a marked section's body: written once per ``--out`` file
    (appended if its markers are missing), not under every study's table."""
    return "\n".join(
        [
            "<!-- written by experiments.report; edits inside the markers are lost -->",
            '### The paper\'s table (Lange et al., Table "results")',
            "",
            "Mean episode length at the end of training, mean (min, max) over 5 seeds, after "
            "1,000,000 steps (StarMazeArm) or 2,000,000 (the other tasks).",
            "",
            *paper_table(),
        ]
    )


def _evaluation(facts: RunFacts) -> str:
    """The run's experiments.evaluate mean, "mean (N episodes)", or "–" if not evaluated."""
    saved = facts.evaluation
    if saved is None:
        return "–"
    if isinstance(saved, str):
        return f"unreadable {saved}"
    other = "" if saved.scheme == EPISODE_SCHEME else f", {saved.scheme}"
    if facts.of_checkpoint:
        other += f", checkpoint at step {saved.agent_steps:,}"  # evaluated while it trained
    return f"{saved.agent.mean:.1f} ({saved.episodes}{other})"


def _verdict(run: Run, facts: RunFacts) -> str:
    """Whether the run learned its task, or "in training" while a training holds it."""
    if facts.in_training:
        return "in training"
    if run.env not in TASKS:
        return "–"
    return TASKS[run.env].verdict(run.final, int(run.steps[-1]), run.n_envs)


def runs_table(
    runs: Sequence[Run], facts: dict[Path, RunFacts], tag: str = TAG, evaluations: bool = True
) -> list[str]:
    """One line per run: where it is, how far it trained and in what time, its final value,
    its evaluation (time and evaluation left out with ``evaluations=False``: runs cut short
    by ``--at-steps``); ``facts`` holds what else is known of each run, by its path."""
    known = {run.path: facts.get(run.path, RunFacts()) for run in runs}
    rows = [
        [
            run.env,
            extractor_title(run.extractor) + (f", {run.variant}" if run.variant else ""),
            run.rollout or "?",
            str(run.seed),
            f"{int(run.steps[-1]):,}",
            _duration(run.train_seconds) if evaluations else "–",
            f"{run.final:.1f}",
            _verdict(run, known[run.path]),
            _evaluation(known[run.path]) if evaluations else "–",
            _rewarded(known[run.path]),
            f"`{run.path}`",
        ]
        for members in group(runs).values()
        for run in members
    ]
    rows.sort(key=lambda r: (task_columns(runs).index(r[0]), r[1], r[2], int(r[3])))
    header = [
        "env",
        "agent",
        "rollout",
        "seed",
        "steps",
        "training time",
        f"final {tag}",
        "verdict",
    ]
    return markdown_table([*header, "evaluation (episodes)", "rewarded episodes", "run"], rows)


def _rewarded(facts: RunFacts) -> str:
    return "–" if facts.rewarded is None else f"{facts.rewarded:,.0f}"


def training_note(runs: Sequence[Run]) -> str:
    """The training time of ``runs`` summed, and how many runs lack a record of it."""
    known = [r.train_seconds for r in runs if r.train_seconds is not None]
    missing = len(runs) - len(known)
    unknown = f"; {missing} run{'s' if missing > 1 else ''} without a record of it" * bool(missing)
    these = "this run" if len(runs) == 1 else f"these {len(runs)} runs"
    return (
        f"Training time of {these}: {_hours(sum(known))} summed "
        "(each run's span of TensorBoard logs, resumed sessions added, the pauses between them "
        "left out; a run that shared its machine with others took longer than it would alone)"
        f"{unknown}.{machines_note(runs)}"
    )


def machines_note(runs: Sequence[Run]) -> str:
    """The CPUs the runs trained on, with how many runs each (" Trained on: AMD EPYC 7B13, no
    AVX-512, 2 CPUs (2 runs); not recorded (10 runs)."); a run that moved counts under each;
    "" where no run records its machine (runs from before run.json held it)."""
    counts = Counter(machine for run in runs for machine in run.machines)
    if not counts:
        return ""
    unrecorded = sum(not run.machines for run in runs)
    parts = [f"{machine} ({_runs(n)})" for machine, n in sorted(counts.items())]
    parts += [f"not recorded ({_runs(unrecorded)})"] * bool(unrecorded)
    return f" Trained on: {'; '.join(parts)}."


def _runs(n: int) -> str:
    return f"{n} run{'s' * (n != 1)}"


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    return f"{seconds:.0f} s" if seconds < 90 else _hours(seconds)


def final_lengths(runs: Sequence[Run]) -> dict[tuple[str, str], np.ndarray]:
    """The final lengths of each (task, agent) cell's runs, by seed."""
    return {key: np.array([r.final for r in members]) for key, members in group(runs).items()}


def csv_rows(runs: Sequence[Run]) -> list[tuple[str, str, int, int, float]]:
    """The rows of the runs' CSV (experiments.reporting.seed_statistics.runs_csv), sorted."""
    return sorted((r.env, r.agent, r.seed, int(r.steps[-1]), float(r.final)) for r in runs)


def statistics_lines(runs: Sequence[Run], drawn: Path | None, table: Path, out: Path) -> list[str]:
    """The statistics over seeds: hSFA's probability of improvement over each agent of
    another extractor (where one shares a task), the aggregate figure (``drawn``, None: not
    drawn) and a link to the runs as CSV (``table``), for a document at ``out``."""
    cells = final_lengths(runs)
    lines = [
        "#### Statistics over seeds",
        "",
        "As rliable computes them (Agarwal et al. 2021; `experiments.reporting.statistics`): the "
        "IQM in each cell above is the mean of the middle half of its seeds' final lengths (with "
        "fewer than 4 seeds, their mean), with a 95 % bootstrap interval over seeds (2,000 "
        "resamples); a cell of 3 seeds has a wide one.",
    ]
    improvement = improvement_table(cells, agent_name)
    if improvement:
        lines += [
            "",
            "The probability that a run of hSFA ends shorter than a run of the other agent on "
            "the same task (ties count a half), with its 95 % interval, resampling both:",
            "",
            *improvement,
        ]
    if drawn is not None:
        lines += [
            "",
            "Scores normalised per task (0: the paper's random policy, 1: its optimal "
            "length); left, each agent's IQM over all its runs of the tasks it ran (agents "
            "that ran other tasks do not compare) with a 95 % interval stratified by task; "
            "right, the share of its runs above each score, in the colour of its name.",
            "",
            f"![aggregate over tasks]({relative(drawn, out)})",
        ]
    return [*lines, "", f"Every run's numbers: [{table.name}]({relative(table, out)})."]


#: where the docs show what the features encode on each layout (maps and read-outs), in
#: the project's root (the report's working folder)
ANALYSIS_DOC = Path("docs/analysis.md")
ANALYSIS_ANCHOR = "what-the-features-encode-on-each-layout"  # its heading's GitHub anchor


def readouts_lines(runs: Sequence[Run], analyses: Sequence[Analysis], out: Path) -> list[str]:
    """Beside the results: each task's layout's heading error and position R² (linear
    read-outs) for the extractors of ``runs`` that ``analyses`` hold a fitted model's summary
    of (of a layout's several, the one of most test frames), linked to :data:`ANALYSIS_DOC`;
    [] if none matches."""
    fitted: dict[tuple[str | None, str], AnalysisSummary] = {}
    for a in sorted(analyses, key=lambda a: a.summary.frames):  # the most frames win
        if a.summary.agent_steps is None and a.summary.finetuned is None:
            fitted[(a.summary.layout, a.summary.extractor)] = a.summary
    tasks = [env for env in task_columns(runs) if env in TASKS]
    extractors = [e for e in EXTRACTORS if e in {r.extractor for r in runs}]
    shown = [e for e in extractors if any((TASKS[t].layout.name, e) in fitted for t in tasks)]
    if not shown:
        return []
    rows = []
    for task in tasks:
        found = [fitted.get((TASKS[task].layout.name, e)) for e in shown]
        rooms = next((f.room for f in found if f is not None and f.room is not None), None)
        rows.append(
            [task, layout_title(TASKS[task].layout.name)]
            + ["–" if f is None else f"{f.heading.mean_error_deg:.1f}" for f in found]
            + ["–" if f is None else f"{f.position.r2_linear:.3f}" for f in found]
            + [_room_cell(f) for f in found]
            + [_box_cell(f) for f in found]
            + ["–" if rooms is None else _frames_cell(rooms)]
        )
    header = ["task", "layout"]
    header += [f"{extractor_title(e)} heading error (deg)" for e in shown]
    header += [f"{extractor_title(e)} position R²" for e in shown]
    header += [f"{extractor_title(e)} room read-out" for e in shown]
    header += [f"{extractor_title(e)} box in view" for e in shown]
    header += ["test frames by room"]
    link = Path(os.path.relpath(ANALYSIS_DOC.resolve(), out.resolve().parent)).as_posix()
    return [
        "#### What the features encode on each task's layout",
        "",
        "Linear read-outs of each fitted model's features on its layout's test set "
        "(`python -m experiments.analyze`): mean heading error, position R², and the room "
        "read-out's balanced accuracy (a logistic regression's mean share of each room's "
        "frames named right, with chance, 1 / rooms, in brackets), then that share room by "
        "room, in the order of `env.rooms` (on WallGap the half the agent starts in, the "
        "other, the gap; rooms seldom visited left out). Box in view: how far the task's "
        "red box, which no fitted model saw in its data, moves the features when it comes "
        "into view (the mean over views of the box, each beside the same pose without it), "
        "in units of the mean distance between two test frames' features. A task that hSFA "
        "loses although "
        "its features encode as much as the other's is lost for another reason than the "
        "representation. "
        f"Feature maps and the method: [analysis.md]({link}#{ANALYSIS_ANCHOR}).",
        "",
        *markdown_table(header, rows),
    ]


def _frames_cell(room: RoomReadout) -> str:
    """The test frames of each room scored, by its index in ``env.rooms``: "0: 76,608 / ..."."""
    return " / ".join(f"{r}: {n:,}" for r, n in zip(room.rooms, room.frames, strict=True))


def _box_cell(summary: AnalysisSummary | None) -> str:
    """A summary's box-in-view ratio, "2.42", or a dash where it has none."""
    if summary is None or summary.box is None or summary.box.ratio is None:
        return "–"
    return f"{summary.box.ratio:.2f}"


def _room_cell(summary: AnalysisSummary | None) -> str:
    """A summary's room read-out, its balanced accuracy with chance and the share of each
    room's frames named right, "0.47 (0.33): 1.00 / 0.11 / 0.31"; a dash where it has none."""
    if summary is None or summary.room is None:
        return "–"
    room = summary.room
    cell = f"{room.balanced_accuracy_linear:.2f} ({room.chance:.2f})"
    if room.recall_linear is None:
        return cell
    return cell + ": " + " / ".join("–" if v is None else f"{v:.2f}" for v in room.recall_linear)


def limit_episodes_lines(runs: Sequence[Run], facts: dict[Path, RunFacts]) -> list[str]:
    """Of each cell's evaluation episodes that ran to the task's limit, how many had the box
    in the room they began in, in how many it came into view, how many ended in that room
    (the StarMaze hub or an arm, a WallGap half, a coloured room), and how many of those with
    the box elsewhere: summed over its evaluated seeds, and after a task's agents the same of
    the random policy where an evaluation of the task played it; [] if no evaluation records
    it."""
    columns, agents = task_columns(runs), agent_rows(runs)
    rows: dict[str, list[list[str]]] = {}  # by task, in column order
    randoms: dict[str, AtLimit] = {}
    for (env, agent), members in sorted(
        group(runs).items(), key=lambda item: (columns.index(item[0][0]), agents.index(item[0][1]))
    ):
        if env not in TASKS:
            continue
        limit = TASKS[env].episode_limit
        saved = [(r.seed, facts.get(r.path, RunFacts()).evaluation) for r in members]
        evaluations = [(seed, e) for seed, e in saved if isinstance(e, Evaluation)]
        counts = [(s, n) for s, e in evaluations if (n := e.agent.at_limit(limit)) is not None]
        if counts:
            cells = [env, agent_name(agent), str(len(counts)), *_limit_cells(counts)]
            rows.setdefault(env, []).append(cells)
        found = _random_counts([e for _, e in evaluations], limit)
        if found is not None:
            randoms.setdefault(env, found)
    for env, found in randoms.items():
        rows.setdefault(env, []).append(_random_row(env, found))
    if not rows:
        return []
    header = ["task", "agent", "seeds", "episodes", "at the limit",
              "of those, box in the room they began in", "of those, box came into view",
              "of those, ended where they began",
              "of those, ended where they began, box elsewhere", "by seed"]  # fmt: skip
    return [
        "#### Where the failed evaluation episodes ended",
        "",
        "Evaluation episodes that ran to the task's step limit: how many had the box in the "
        "room they began in (`box_in_start_room` in `evaluation.json`; a dash: not recorded), "
        "in how many the box came into view at some step (`box_seen`: its centre in the "
        "camera's horizontal field of view, no wall between, the last frame included), how "
        "many ended in that room (`ended_in_start_room`: the StarMaze hub or the arm, the "
        "WallGap side of the wall, the coloured room), and how many of those had the box in "
        "another room (an agent that left and came back counts too). Random: a uniformly "
        "random policy's episodes from the start states most of the task's evaluations "
        "played (`experiments.evaluate` without `--no-random`), for how often an agent that "
        "does not search ends where it began.",
        "",
        *markdown_table(header, [row for task in columns for row in rows.get(task, [])]),
    ]


def _random_counts(evaluations: Sequence[Evaluation], limit: int) -> AtLimit | None:
    """:meth:`PolicyEpisodes.at_limit` of the random policy's episodes of the start states
    that most of ``evaluations`` played (their first seed, number and scheme); None if no
    evaluation of those played the random policy."""

    def played(e: Evaluation) -> tuple:
        return e.seed, e.episodes, e.scheme

    if not evaluations:
        return None
    common = Counter(map(played, evaluations)).most_common(1)[0][0]
    for e in evaluations:
        if played(e) == common and e.random is not None:
            return e.random.at_limit(limit)
    return None


def _random_row(env: str, counts: AtLimit) -> list[str]:
    """A row of :func:`limit_episodes_lines` for the random policy's episodes of ``env``."""
    return [env, "Random", "–", *_limit_cells([(0, counts)])[:-1], "–"]


def _limit_cells(counts: Sequence[tuple[int, AtLimit]]) -> list[str]:
    """The cells of a row of :func:`limit_episodes_lines` from each seed's counts: the
    episodes, those at the limit, then of those the box at home, the box seen, stayed, stayed
    with the box elsewhere (a dash unless every seed records the box's room, or whether it
    was seen), and the counts by seed."""
    episodes, failed, stayed = (sum(getattr(c, name) for _, c in counts)
                                for name in ("episodes", "failed", "stayed"))  # fmt: skip

    def share(n: int) -> str:
        return f"{n:,} ({n / failed:.0%})" if failed else f"{n:,}"

    def total(name: str) -> str:
        numbers = [getattr(c, name) for _, c in counts]
        return share(sum(numbers)) if all(n is not None for n in numbers) else "–"

    boxed, saw, away = total("boxed"), total("saw"), total("stayed_away")
    by_seed = [f"s{seed}: {c.stayed} of {c.failed}" if c.failed else f"s{seed}: none"
               for seed, c in counts]  # fmt: skip
    return [f"{episodes:,}", f"{failed:,}", boxed, saw, share(stayed), away, ", ".join(by_seed)]


def replace_section(text: str, name: str, body: str) -> str:
    """``text`` with the lines between ``<!-- name:start -->`` and ``<!-- name:end -->``
    replaced by ``body``; the marked section is appended when the markers are missing.

    Raises:
        ValueError: only one of the markers is present, or they are out of order.
    """
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    i, j = text.find(start), text.find(end)
    section = f"{start}\n{body.rstrip()}\n{end}"
    if i < 0 and j < 0:
        return (text.rstrip() + "\n\n" if text.strip() else "") + section + "\n"
    if i < 0 or j < i:
        raise ValueError(f"the markers {start} and {end} are missing or out of order; fix them")
    return text[:i] + section + text[j + len(end) :]


def results_section(
    runs: Sequence[Run],
    skipped: Sequence[str],
    curves: dict[str, Path],
    out: Path,
    tag: str = TAG,
    section: str = "results-table",
    notes: Sequence[str] = (),
    at_steps: int | None = None,
    statistics: Sequence[str] = (),
    paper_rows: Sequence[str] = (),
    runs_lines: Sequence[str] = (),
    command: str = "python -m experiments.report",
    beside: Sequence[Sequence[str]] = (),
    tasks: Sequence[str] = (),
) -> str:
    """The section of a study's table: the paper's table for ``runs`` with its notes and
    the lines that go beside it (``beside``: :func:`readouts_lines`,
    :func:`limit_episodes_lines`), the statistics (``statistics``), the runs table
    (``runs_lines``, :func:`runs_table`), the runs left out (``skipped``) and the curve plots
    (``curves``), for a document at ``out``; ``command`` is the command line that wrote it;
    ``tasks``: the tasks asked for, a column each even before a run of it has finished."""
    when = "at the end of training" if at_steps is None else f"after {at_steps:,} steps"
    lines = [
        "<!-- written by experiments.report; edits inside the markers are lost -->",
        f"### Mean episode length {when}",
        "",
        f"Written by `{command}`.",
        "",
        ("Last logged" if at_steps is None else f"At the update that reached {at_steps:,} steps,")
        + f" `{tag}` (SB3: mean length of the last 100 training episodes) of each "
        "run; mean over seeds with (min, max). Random and optimal rows: the paper's numbers. "
        "Every PPO update sees 128 fresh steps (10 epochs of one minibatch of 128): rows "
        f"without a label collected them as 16 environments x 8 steps ({DEFAULT_ROLLOUT}, "
        "`experiments.train`'s default), rows marked paper-exact as one environment x 128 "
        "steps (`--paper-exact`, the paper's setting).",
        "",
        f"Cells: {seeds_note(runs)}; the paper's: 5 seeds x 1,000,000 (StarMazeArm) or "
        "2,000,000 steps.",
        *[line for note in notes for line in ("", note)],
        "",
        *results_table(runs, paper_rows, tasks),
        "",
        *[line for part in beside if part for line in (*part, "")],
        *statistics,
        *([""] if statistics else []),
        "#### Runs",
        "",
        *runs_lines,
        *(["", training_note(runs)] if at_steps is None else []),
    ]
    if skipped:
        lines += ["", "Not included:", "", *[f"- {s}" for s in skipped]]
    lines += ["", "#### Training curves", ""]
    for env, path in curves.items():
        lines += [f"![{env} training curves]({relative(path, out)})", ""]
    return "\n".join(lines).rstrip()


def relative(path: Path, out: Path) -> str:
    try:
        return path.resolve().relative_to(out.resolve().parent).as_posix()
    except ValueError:
        return path.resolve().as_posix()


#: the columns of :func:`representations_section`'s table, one row per analysis
_READOUT_HEADER = [
    "layout",
    "features",
    "test frames",
    "heading error, mean (deg)",
    "median (deg)",
    "mean, kNN (deg)",
    "position R², linear",
    "R², kNN",
    "error, linear",
    "error, kNN",
    "error, guessing the mean",
    "room, logistic / kNN (chance)",
    "box in view",
    "whitened slowness",
]

_READOUTS_INTRO = (
    "Regressions fitted on the first half of each test set, scored on the second "
    "(`python -m experiments.analyze`). Heading: the paper's two linear regressions to sin "
    "and cos (mean, median absolute error), and a k-nearest-neighbour regressor instead "
    "(how much heading information a linear read-out leaves unused). Position: R² and mean "
    "error in world units of a linear map and of kNN, beside guessing the mean position. "
    "Room: the balanced accuracy of a logistic regression and of kNN naming the layout's "
    "room of each frame, beside chance (1 / rooms). Box in view: the distance the "
    "features move when the layout's first task's red box comes into view, over the mean "
    "distance between two test frames' features. "
    "Whitened slowness: the mean delta value of the features once whitened together on "
    "the test set, trace(C^-1 C_dot) / F (lower is slower; independent of scale and "
    "mixing), over the features that are not constant on it."
)


def representations_section(
    analyses: Sequence[Analysis], out: Path, command: str = "python -m experiments.report"
) -> str:
    """Heading and position read-outs side by side, and the feature maps (their copies), for
    a document at ``out``, written by ``command``."""
    rows, images, commands, by_layer = [], [], [], []
    for a in in_figure_order(analyses):
        s = a.summary
        if s.model is not None and s.data is not None:
            commands.append(_analyze_command(a))
        layout, features = layout_title(s.layout), _features_title(s)
        rows.append([layout, features, *_readout_cells(s)])
        if s.heading_by_layer is not None:
            by_layer.append(
                [layout, features]
                + [
                    f"{r.mean_error_deg:.1f} / {r.median_error_deg:.1f} ({_layer_values(r)})"
                    for r in s.heading_by_layer
                ]
            )
        if a.image is not None:
            images.append((f"{features}, {layout}", a.image))
    lines = [
        "<!-- written by experiments.report; edits inside the markers are lost -->",
        "### Heading and position read-outs (`python -m experiments.analyze`)",
        "",
        f"Written by `{command}`.",
        "",
        _READOUTS_INTRO,
        "",
        *markdown_table(_READOUT_HEADER, rows),
        "",
    ]
    if by_layer:
        lines += _per_layer_table(by_layer)
    if commands:
        lines += ["Made with:", "", "```bash", *commands, "```", ""]
    for caption, path in images:
        lines += [f"**{caption}**: first 6 features over the top view", ""]
        lines += [f"![{caption}]({relative(path, out)})", ""]
    return "\n".join(lines)


def in_figure_order(analyses: Sequence[Analysis]) -> list[Analysis]:
    """``analyses`` by layout, then extractor in the order of the paper's representation
    figures (the fitted ones, then the CNNs; unknown ones after), then folder."""
    layouts = list(LAYOUTS) + sorted(
        {a.summary.layout or "unknown" for a in analyses} - set(LAYOUTS)
    )
    known = sorted(EXTRACTORS, key=lambda name: not EXTRACTORS[name].fitted)
    extractor_order = [*known, *sorted({a.summary.extractor for a in analyses} - set(known))]

    def key(a: Analysis) -> tuple[int, int, str]:
        return (
            layouts.index(a.summary.layout or "unknown"),
            extractor_order.index(a.summary.extractor),
            str(a.folder),
        )

    return sorted(analyses, key=key)


def _analyze_command(a: Analysis) -> str:
    """The ``experiments.analyze`` command line that wrote the analysis ``a``."""
    s = a.summary
    return (
        f"python -m experiments.analyze --extractor {s.extractor} --model {s.model} "
        f"--data {s.data} --out {a.folder}"
        + (" --per-layer" if s.heading_by_layer is not None else "")
    )


def _features_title(s: AnalysisSummary) -> str:
    """The features an analysis summary ``s`` read out from, with what sets them apart."""
    features = extractor_title(s.extractor)
    if s.agent_steps is not None:
        features += f" (agent of {s.agent_steps:,} steps)"
    if s.finetuned is not None:
        features += " (fine-tuned)"
    if s.constant_features:
        features += f" ({s.constant_features} of {s.n_features} features constant)"
    return features


def _readout_cells(s: AnalysisSummary) -> list[str]:
    """The figures of an analysis summary ``s``: the columns of :data:`_READOUT_HEADER` after
    layout and features."""
    h, p = s.heading, s.position
    return [
        f"{s.frames:,}",
        f"{h.mean_error_deg:.1f}",
        f"{h.median_error_deg:.1f}",
        f"{h.knn_mean_error_deg:.1f}" if h.knn_mean_error_deg is not None else "–",
        f"{p.r2_linear:.3f}",
        f"{p.r2_knn:.3f}",
        f"{p.mean_error_linear:.2f}",
        f"{p.mean_error_knn:.2f}",
        f"{p.mean_error_constant:.2f}",
        "–"
        if s.room is None
        else f"{s.room.balanced_accuracy_linear:.2f} / {s.room.balanced_accuracy_knn:.2f} "
        f"({s.room.chance:.2f})",
        _box_cell(s),
        f"{s.whitened_slowness:.4f}" if s.whitened_slowness is not None else "–",
    ]


def _layer_values(readout: LayerReadout) -> str:
    """A layer's values, and the principal components it was read through, if any."""
    pcs = readout.extra.get("principal_components")
    return f"{readout.n_values:,}" + (f" -> {pcs:,} PCs" if pcs else "")


def _per_layer_table(by_layer: list[list[str]]) -> list[str]:
    """Markdown lines of the heading read-out from every layer; rows of fewer layers are
    padded with dashes."""
    depth = max(len(row) for row in by_layer) - 2
    return [
        "Heading read out the same way from every layer's whole output (`--per-layer`), "
        "mean / median error in degrees (values per frame): where the hierarchy keeps or "
        "loses heading.",
        "",
        *markdown_table(
            ["layout", "features", *(f"layer {i + 1}" for i in range(depth))],
            [row + ["–"] * (depth + 2 - len(row)) for row in by_layer],
        ),
        "",
    ]


#: the columns of :func:`finetune_section`'s table, one row per layout and data size
_FINETUNE_HEADER = [
    "layout",
    "training frames",
    "whitened slowness, closed form",
    "fine-tuned",
    "change",
    "heading error (deg), closed form",
    "fine-tuned",
    "fine-tuning",
]


def finetune_section(rows: Sequence[FinetuneComparison], command: str) -> str:
    """Closed-form against fine-tuned hSFA by layout and data size (``experiments.hsfa_variants
    --finetune`` rows), with the machines the fine-tuning ran on, written by ``command``."""

    def order(row: FinetuneComparison) -> tuple[int, int]:
        layout = layout_of(row.train)
        return (list(LAYOUTS).index(layout.name) if layout else len(LAYOUTS), row.frames)

    def number(value: float | None, digits: int) -> str:
        return "–" if value is None else f"{value:.{digits}f}"

    lines = []
    for row in sorted(rows, key=order):
        layout = layout_of(row.train)
        change = row.change()
        result = row.finetune_result
        lines.append([
            layout.title if layout else row.train,
            f"{row.frames:,}",
            number(row.closed_form.get("test_whitened_slowness"), 4),
            number(row.finetuned.get("test_whitened_slowness"), 4),
            "–" if change is None else f"{change:+.1%}",
            number(row.closed_form.get("heading_mean_error_deg"), 1),
            number(row.finetuned.get("heading_mean_error_deg"), 1),
            f"{result.get('steps', 0):,} steps, {row.finetune_seconds:.0f} s "
            f"({result.get('stopped', '?')})",
        ])  # fmt: skip
    machines = sorted({f"{r.machine}, {r.threads} torch thread(s)" for r in rows})
    shares = sorted({(r.frames, r.extra.get("held_out", HELD_OUT)) for r in rows})
    wider = [f"{share:.0%} of {frames:,}" for frames, share in shares if share != HELD_OUT]
    held_out = f"{HELD_OUT:.0%}" + (
        f" ({', '.join(wider)} frames: the least that leaves both parts enough)" if wider else ""
    )
    return "\n".join([
        "<!-- written by experiments.report; edits inside the markers are lost -->",
        "### Fine-tuned against closed-form hSFA, by layout and data size",
        "",
        f"Written by `{command}`.",
        "",
        "Each row: the paper's hSFA fitted in closed form on the training frames but a "
        f"held-out tail of {held_out}, then fine-tuned end to end with `HSFA.finetune`'s "
        "defaults, which score that tail for early stopping; both scored on the layout's test "
        "set: whitened slowness (lower is slower) and the mean heading error of the paper's "
        "linear read-out. Fine-tuning ran on " + "; ".join(machines) + ".",
        "",
        *markdown_table(_FINETUNE_HEADER, lines),
    ])  # fmt: skip
