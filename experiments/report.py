"""The paper's results table and training curves, from the TensorBoard logs of every run.

    python -m experiments.report runs/ --out docs/results.md
    python -m experiments.report runs/ --analyses reports/ --out docs/results.md
    python -m experiments.report runs/ runs/reduced/ --out docs/results.md   # several folders

Finds every run in each RUNS folder (a subfolder holding TensorBoard event files, named
``<Env>_<extractor>_s<seed>`` by ``experiments.train``, whose ``run.json`` is read when
present) and reports the last logged value of ``rollout/ep_len_mean`` (SB3's mean length of
the last 100 episodes) per run, aggregated over seeds as mean (min, max), beside the paper's
random and optimal rows. One training-curve plot per environment shows the mean over seeds
with min-max shading.

Only the part of ``--out`` between ``<!-- results-table:start -->`` and
``<!-- results-table:end -->`` is replaced (the section is appended if the markers are missing),
so hand-written text around it survives; ``--section NAME`` writes another study's table
between ``NAME`` markers instead. The paper's whole table goes once per file into the
``paper-table`` section (appended if its markers are missing). With ``--analyses``, the
``summary.json`` files of ``experiments.analyze`` under that folder fill a second marked
section, ``representations``, with heading and position read-outs side by side, and their
feature maps are copied beside the curves.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from experiments.interrupts import run_command
from experiments.options import output_file, output_folder
from experiments.registry import (
    EXTRACTORS,
    LAYOUTS,
    PAPER_EXTRACTORS,
    PAPER_TABLE,
    TASKS,
    extractor_title,
    layout_title,
)
from experiments.runs import (
    DEFAULT_ROLLOUT,
    EPISODE_SCHEME,
    SEQUENTIAL_SCHEME,
    TAG,
    Run,
    RunFiles,
    analysis_summary,
    claim_run,
    find_runs,
    read_scalars,
    writing,
)
from experiments.seed_statistics import aggregate_figure, improvement_table, iqm_text, runs_csv
from experiments.study import SCALES
from torch_sfa.io import atomic_path

__all__ = [
    "Run",
    "find_runs",
    "read_scalars",
    "replace_section",
    "results_table",
    "main",
]


REFERENCE_ROWS = (("random", "Random"), ("optimal", "Optimal"))


def agent_name(agent: str) -> str:
    """ "hsfa" -> "hSFA"; "hsfa, paper-exact" -> "hSFA, paper-exact"."""
    extractor, _, rollout = agent.partition(", ")
    name = extractor_title(extractor)
    return f"{name}, {rollout}" if rollout else name


def _group(runs: Iterable[Run]) -> dict[tuple[str, str], list[Run]]:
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


def _columns(runs: Sequence[Run]) -> list[str]:
    """The tasks that runs were trained on, in the paper's order, then any others."""
    envs = {r.env for r in runs}
    return [*(t for t in TASKS if t in envs), *sorted(envs - set(TASKS))]


def _agents(runs: Sequence[Run], extra: Sequence[str] = ()) -> list[str]:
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


def _markdown_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def results_table(runs: Sequence[Run], paper_rows: Sequence[str] = ()) -> list[str]:
    """The paper's table for ``runs``: final mean episode length, mean (min, max) over seeds.

    Each task's column is followed by the paper's cell for the same agent. The lowest mean
    of each column among the agents is bold, as in the paper. The random and optimal rows are
    the paper's (:data:`PAPER_TABLE`); each of ``paper_rows`` (extractors) without runs gets
    a row too, "not run here" beside the paper's cells.
    """
    groups = _group(runs)
    columns = _columns(runs)
    finals = {key: np.array([r.final for r in members]) for key, members in groups.items()}
    best = {
        env: min((v.mean() for (e, _), v in finals.items() if e == env), default=None)
        for env in columns
    }
    rows = []
    missing = [agent for agent in paper_rows if agent not in {r.agent for r in runs}]
    for agent in _agents(runs, missing):
        row = [agent_name(agent)]
        for env in columns:
            v = finals.get((env, agent))
            if v is None:
                row.append("not run here" if agent in missing else "–")
            elif len(v) == 1:  # no spread to show
                row.append(_cell(v[0], None, None, v[0] == best[env]) + " (1 seed)")
            else:
                cell = _cell(v.mean(), v.min(), v.max(), v.mean() == best[env])
                row.append(f"{cell}; median {np.median(v):.0f}; {iqm_text(v)}" + _learned(env, v))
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
    return _markdown_table(header, rows)


def _learned(env: str, finals: np.ndarray) -> str:
    """ "; 2 of 3 learned" by the task's threshold (experiments.registry.Task), or ""."""
    task = TASKS.get(env)
    if task is None:
        return ""
    learned = sum(task.verdict(v) == "learned" for v in finals)
    return f"; {learned} of {len(finals)} learned"


def seeds_note(runs: Sequence[Run]) -> str:
    """ "3 seeds x 300,032 steps" per (task, agent) cell, "1 to 3 seeds x ..." where cells of
    the same steps have different seed counts, one part per step count; step counts within
    1 % of each other (runs stopped and resumed mid-rollout end a few steps later) are one
    part, "300,032 to 300,064 steps"."""
    cells = sorted(
        (int(np.median(steps)), len(steps), min(steps), max(steps))
        for steps in ([int(r.steps[-1]) for r in members] for members in _group(runs).values())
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


def study_note(root: Path, section: str | None = None) -> list[str]:
    """What ``experiments.reproduce`` recorded of the studies in ``root`` (``study-<scale>.json``,
    one per scale that wrote runs there), if any; with ``section``, only of the scales whose
    table goes there (two scales may share a runs folder, each with its own table)."""
    lines = []
    for path in sorted(root.glob("study*.json")):
        try:
            saved = json.loads(path.read_text())
            if not isinstance(saved, dict):
                raise TypeError(f"a {type(saved).__name__}, not a study record")
            scale = SCALES.get(saved.get("scale"))
            if section is not None and scale is not None and scale.section != section:
                continue
            sessions = saved["sessions"]
            wall = sum(s["wall_s"] for s in sessions)
            ok = sum(s["status"] == "ok" for s in saved["steps"].values())
        except (ValueError, KeyError, TypeError) as err:
            lines.append(f"(unreadable {path}: {err})")
            continue
        cpus = sorted({s["cpus"] for s in sessions})
        lines.append(
            f"Made by `python -m experiments.reproduce --scale {saved.get('scale', '?')}`: "
            f"{ok} steps finished, in {_hours(wall)} of wall time over {len(sessions)} "
            f"session{'s' if len(sessions) > 1 else ''} with {'/'.join(map(str, cpus))} Ray CPUs "
            "(`--cpus`, which may exceed the machine's cores; time spent before the steps were "
            "run through experiments.reproduce, or on runs made by hand, is not counted)."
        )
        if saved.get("reduced"):
            lines.append(f"Reduced from the paper's study: {saved['reduced']}.")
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
    return _markdown_table(["agent", *TASKS], rows)


#: the marked section that holds the paper's whole table, once per file the report writes
PAPER_SECTION = "paper-table"


def paper_section() -> str:
    """The paper's whole table as a marked section's body: written once per ``--out`` file
    (appended if its markers are missing), not under every study's table."""
    return "\n".join(
        [
            "<!-- written by python -m experiments.report; edits inside the markers are lost -->",
            '### The paper\'s table (Lange et al., Table "results")',
            "",
            "Mean episode length at the end of training, mean (min, max) over 5 seeds, after "
            "1,000,000 steps (StarMazeArm) or 2,000,000 (the other tasks).",
            "",
            *paper_table(),
        ]
    )


def _evaluation(run: Run) -> str:
    """The run's experiments.evaluate mean, "mean (N episodes)", or "–" if not evaluated."""
    path = RunFiles(run.path).evaluation
    if not path.is_file():
        return "–"
    try:
        saved = json.loads(path.read_text())
        scheme = saved.get("scheme", SEQUENTIAL_SCHEME)
        other = "" if scheme == EPISODE_SCHEME else f", {scheme}"
        files = RunFiles(run.path)
        steps = saved.get("agent_steps")
        if saved.get("agent_file") == files.checkpoint.name and (
            not files.final.is_file() or steps < files.trained_steps()
        ):
            other += f", checkpoint at step {steps:,}"  # evaluated while it trained
        return f"{saved['agent']['mean']:.1f} ({saved['episodes']}{other})"
    except (ValueError, KeyError, TypeError):
        return f"unreadable {path.name}"


def _rewarded(run: Run) -> str:
    """The training episodes that found the target, from curve.json's diagnostics, or "–"."""
    try:
        kept = RunFiles(run.path).read_curve().get("diagnostics", {})
        return f"{kept['diagnostics/rewarded_episodes']['values'][-1]:,.0f}"
    except (ValueError, KeyError, IndexError, TypeError):
        return "–"


def _verdict(run: Run) -> str:
    """Whether the run learned its task, or "in training" while a training holds it."""
    if claim_run(run.path).holder() is not None:
        return "in training"
    return TASKS[run.env].verdict(run.final) if run.env in TASKS else "–"


def runs_table(runs: Sequence[Run], tag: str = TAG, evaluations: bool = True) -> list[str]:
    """One line per run: where it is, how far it trained and in what time, its final value,
    its evaluation (time and evaluation left out with ``evaluations=False``: runs cut short
    by ``--at-steps``)."""
    rows = [
        [
            run.env,
            extractor_title(run.extractor) + (f", {run.variant}" if run.variant else ""),
            run.rollout or "?",
            str(run.seed),
            f"{int(run.steps[-1]):,}",
            _duration(run.train_seconds) if evaluations else "–",
            f"{run.final:.1f}",
            _verdict(run),
            _evaluation(run) if evaluations else "–",
            _rewarded(run),
            f"`{run.path}`",
        ]
        for members in _group(runs).values()
        for run in members
    ]
    rows.sort(key=lambda r: (_columns(runs).index(r[0]), r[1], r[2], int(r[3])))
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
    return _markdown_table([*header, "evaluation (episodes)", "rewarded episodes", "run"], rows)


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
        f"{unknown}."
    )


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    return f"{seconds:.0f} s" if seconds < 90 else _hours(seconds)


def seed_band(
    runs: Sequence[Run], points: int = 200
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean, min and max over seeds of the curves, on a common step grid.

    Each curve is interpolated linearly inside its own logged range only; a grid point counts
    the seeds that reached it. Returns ``(steps, mean, low, high)``, grid points without any
    seed dropped.
    """
    grid = np.linspace(0, max(int(r.steps[-1]) for r in runs), points)
    curves = np.full((len(runs), points), np.nan)
    for i, run in enumerate(runs):
        inside = (grid >= run.steps[0]) & (grid <= run.steps[-1])
        curves[i, inside] = np.interp(grid[inside], run.steps, run.values)
    seen = ~np.isnan(curves).all(0)
    curves = curves[:, seen]
    return grid[seen], np.nanmean(curves, 0), np.nanmin(curves, 0), np.nanmax(curves, 0)


def plot_curves(path: Path, env: str, runs: Sequence[Run]) -> None:
    """Training curves of every agent on ``env``: mean over seeds, min-max shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    groups = _group(runs)
    for agent in _agents(runs):
        members = groups.get((env, agent))
        if not members:
            continue
        steps, mean, low, high = seed_band(members)
        label = f"{agent_name(agent)} ({len(members)})"
        line = ax.plot(steps, mean, lw=1.4, label=label)[0]
        ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.2, linewidth=0)
    for key, label in REFERENCE_ROWS:
        if env in PAPER_TABLE[key]:
            ax.axhline(
                PAPER_TABLE[key][env][0],
                color="0.4",
                lw=0.9,
                ls="--" if key == "random" else ":",
                label=f"{label} (paper)",
            )
    ax.set_xlabel("environment steps")
    ax.set_ylabel("mean episode length")
    ax.set_title(f"{env}: mean over seeds (number in brackets), min-max shaded", fontsize=9)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)


def statistics_lines(runs: Sequence[Run], figure: Path, table: Path, out: Path) -> list[str]:
    """The statistics over seeds: hSFA's probability of improvement over each agent of
    another extractor (where one shares a task), the aggregate figure of a table with more
    than one cell (written to ``figure``) and the runs as CSV (``table``)."""
    cells = {key: np.array([r.final for r in members]) for key, members in _group(runs).items()}
    rows = [(r.env, r.agent, r.seed, int(r.steps[-1]), float(r.final)) for r in runs]
    runs_csv(table, sorted(rows))
    lines = [
        "#### Statistics over seeds",
        "",
        "As rliable computes them (Agarwal et al. 2021; `experiments.statistics`): the IQM in "
        "each cell above is the mean of the middle half of its seeds' final lengths (with "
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
    drawn = aggregate_figure(figure, cells, agent_name) if len(cells) > 1 else None
    if drawn is not None:
        lines += [
            "",
            "Scores normalised per task (0: the paper's random policy, 1: its optimal "
            "length); left, each agent's IQM over all its runs of the tasks it ran (agents "
            "that ran other tasks do not compare) with a 95 % interval stratified by task; "
            "right, the share of its runs above each score, in the colour of its name.",
            "",
            f"![aggregate over tasks]({_relative(drawn, out)})",
        ]
    return [*lines, "", f"Every run's numbers: [{table.name}]({_relative(table, out)})."]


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
) -> str:
    command = "experiments.report" + ("" if section == "results-table" else f" --section {section}")
    when = "at the end of training" if at_steps is None else f"after {at_steps:,} steps"
    if at_steps is not None:
        command += f" --at-steps {at_steps}"
    lines = [
        "<!-- written by python -m experiments.report; edits inside the markers are lost -->",
        f"### Mean episode length {when} (`python -m {command}`)",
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
        *results_table(runs, paper_rows),
        "",
        *statistics,
        *([""] if statistics else []),
        "#### Runs",
        "",
        *runs_table(runs, tag, evaluations=at_steps is None),
        *(["", training_note(runs)] if at_steps is None else []),
    ]
    if skipped:
        lines += ["", "Not included:", "", *[f"- {s}" for s in skipped]]
    lines += ["", "#### Training curves", ""]
    for env, path in curves.items():
        lines += [f"![{env} training curves]({_relative(path, out)})", ""]
    return "\n".join(lines).rstrip()


def _relative(path: Path, out: Path) -> str:
    try:
        return path.resolve().relative_to(out.resolve().parent).as_posix()
    except ValueError:
        return path.resolve().as_posix()


def read_analyses(root: Path) -> list[dict[str, Any]]:
    """The ``summary.json`` of every ``experiments.analyze`` output folder directly in ``root``."""
    summaries = []
    for path in sorted(analysis_summary(folder) for folder in root.iterdir()):
        if not path.is_file():
            continue
        summary = json.loads(path.read_text())
        if "heading" in summary and "position" in summary:
            summaries.append({**summary, "_dir": path.parent})
    return summaries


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
    "whitened slowness",
]

_READOUTS_INTRO = (
    "Regressions fitted on the first half of each test set, scored on the second "
    "(`python -m experiments.analyze`). Heading: the paper's two linear regressions to sin "
    "and cos (mean, median absolute error), and a k-nearest-neighbour regressor instead "
    "(how much heading information a linear read-out leaves unused). Position: R² and mean "
    "error in world units of a linear map and of kNN, beside guessing the mean position. "
    "Whitened slowness: the mean delta value of the features once whitened together on "
    "the test set, trace(C^-1 C_dot) / F (lower is slower; independent of scale and "
    "mixing), over the features that are not constant on it."
)


def representations_section(summaries: Sequence[dict[str, Any]], img_dir: Path, out: Path) -> str:
    """Heading and position read-outs side by side; copies each feature map into ``img_dir``."""
    rows, images, commands, by_layer = [], [], [], []
    for s in _in_figure_order(summaries):
        if "model" in s and "data" in s:
            commands.append(_analyze_command(s))
        layout, features = layout_title(s.get("layout")), _features_title(s)
        rows.append([layout, features, *_readout_cells(s)])
        if "heading_by_layer" in s:
            by_layer.append(
                [layout, features]
                + [
                    f"{r['mean_error_deg']:.1f} / {r['median_error_deg']:.1f} ({r['n_values']:,})"
                    for r in s["heading_by_layer"]
                ]
            )
        source = s["_dir"] / s["figures"]["feature_maps"]
        if source.is_file():
            target = img_dir / f"{s['_dir'].name}_feature_maps.png"
            with atomic_path(target) as tmp:
                shutil.copyfile(source, tmp)
            images.append((f"{features}, {layout}", target))
    lines = [
        "<!-- written by python -m experiments.report --analyses; edits inside are lost -->",
        "### Heading and position read-outs (`python -m experiments.analyze`)",
        "",
        _READOUTS_INTRO,
        "",
        *_markdown_table(_READOUT_HEADER, rows),
        "",
    ]
    if by_layer:
        lines += _per_layer_table(by_layer)
    if commands:
        lines += ["Made with:", "", "```bash", *commands, "```", ""]
    for caption, path in images:
        lines += [f"**{caption}**: first 6 features over the top view", ""]
        lines += [f"![{caption}]({_relative(path, out)})", ""]
    return "\n".join(lines)


def _in_figure_order(summaries: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """``summaries`` by layout, then extractor in the order of the paper's representation
    figures (the fitted ones, then the CNNs; unknown ones after), then folder."""
    layouts = list(LAYOUTS) + sorted(
        {s.get("layout") or "unknown" for s in summaries} - set(LAYOUTS)
    )
    known = sorted(EXTRACTORS, key=lambda name: not EXTRACTORS[name].fitted)
    extractor_order = [*known, *sorted({s["extractor"] for s in summaries} - set(known))]

    def key(s: dict[str, Any]) -> tuple[int, int, str]:
        return (
            layouts.index(s.get("layout") or "unknown"),
            extractor_order.index(s["extractor"]),
            str(s["_dir"]),
        )

    return sorted(summaries, key=key)


def _analyze_command(s: dict[str, Any]) -> str:
    """The ``experiments.analyze`` command line that wrote the analysis summary ``s``."""
    return (
        f"python -m experiments.analyze --extractor {s['extractor']} --model {s['model']} "
        f"--data {s['data']} --out {s['_dir']}"
        + (" --per-layer" if "heading_by_layer" in s else "")
    )


def _features_title(s: dict[str, Any]) -> str:
    """The features an analysis summary ``s`` read out from, with what sets them apart."""
    features = extractor_title(s["extractor"])
    if "agent_steps" in s:
        features += f" (agent of {s['agent_steps']:,} steps)"
    if "finetuned" in s:
        features += " (fine-tuned)"
    if s.get("constant_features"):
        features += f" ({s['constant_features']} of {s['n_features']} features constant)"
    return features


def _readout_cells(s: dict[str, Any]) -> list[str]:
    """The figures of an analysis summary ``s``: the columns of :data:`_READOUT_HEADER` after
    layout and features."""
    h, p = s["heading"], s["position"]
    return [
        f"{s['frames']:,}",
        f"{h['mean_error_deg']:.1f}",
        f"{h['median_error_deg']:.1f}",
        f"{h['knn_mean_error_deg']:.1f}" if "knn_mean_error_deg" in h else "–",
        f"{p['r2_linear']:.3f}",
        f"{p['r2_knn']:.3f}",
        f"{p['mean_error_linear']:.2f}",
        f"{p['mean_error_knn']:.2f}",
        f"{p['mean_error_constant']:.2f}",
        f"{s['whitened_slowness']:.4f}" if s.get("whitened_slowness") is not None else "–",
    ]


def _per_layer_table(by_layer: list[list[str]]) -> list[str]:
    """Markdown lines of the heading read-out from every layer; rows of fewer layers are
    padded with dashes."""
    depth = max(len(row) for row in by_layer) - 2
    return [
        "Heading read out the same way from every layer's whole output (`--per-layer`), "
        "mean / median error in degrees (values per frame): where the hierarchy keeps or "
        "loses heading.",
        "",
        *_markdown_table(
            ["layout", "features", *(f"layer {i + 1}" for i in range(depth))],
            [row + ["–"] * (depth + 2 - len(row)) for row in by_layer],
        ),
        "",
    ]


def up_to(run: Run, step: int) -> Run:
    """``run`` as if it had been trained for ``step`` steps: its curve ends at the first
    value logged at or after ``step`` (the update that reached it)."""
    end = int(np.searchsorted(run.steps, step)) + 1
    return dataclasses.replace(run, steps=run.steps[:end], values=run.values[:end])


def _names(text: str) -> list[str]:
    """ "a,b" -> ["a", "b"] (a comma-separated option)."""
    return text.split(",")


def _seeds(text: str) -> list[int]:
    """ "0,1" -> [0, 1]; anything else is a usage error that shows the expected form."""
    try:
        return [int(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of seeds; write e.g. --seeds 0,1,2"
        ) from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.report",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "runs",
        type=Path,
        nargs="*",
        metavar="RUNS",
        help="folder(s) of training runs (none: only the --analyses section)",
    )
    parser.add_argument("--out", type=output_file, default=Path("docs/results.md"))
    parser.add_argument(
        "--img-dir",
        type=output_folder,
        default=None,
        help="where plots go (default: img/ beside --out)",
    )
    parser.add_argument(
        "--analyses", type=Path, default=None, help="folder of experiments.analyze outputs"
    )
    parser.add_argument(
        "--analyses-section",
        default="representations",
        help="name of the marked section the --analyses tables replace (default representations)",
    )
    parser.add_argument("--tag", default=TAG, help=f"scalar to report (default {TAG})")
    parser.add_argument(
        "--min-steps",
        type=int,
        default=0,
        help="leave out (and list) runs that have not reached this many steps yet",
    )
    parser.add_argument(
        "--extractors",
        type=_names,
        default=None,
        metavar="NAME,NAME",
        help="table only these agents (e.g. hsfa,hsfa-online); default all",
    )
    parser.add_argument(
        "--paper-rows",
        type=_names,
        default=None,
        metavar="NAME,NAME",
        help="rows of these extractors even without runs: 'not run here' beside the paper's",
    )
    parser.add_argument(
        "--tasks",
        type=_names,
        default=None,
        metavar="TASK,TASK",
        help="table only runs of these tasks (e.g. StarMazeArm); default all",
    )
    parser.add_argument(
        "--seeds",
        type=_seeds,
        default=None,
        metavar="N,N",
        help="table only runs of these seeds (a study that shares its runs folder with a "
        "larger one); default all",
    )
    parser.add_argument(
        "--at-steps",
        type=int,
        default=None,
        help="compare runs at this step: each curve ends at the first value logged at or "
        "after it, the update that reached it (runs that have not are left out and listed); "
        "evaluations are of the final agents",
    )
    parser.add_argument(
        "--section",
        default="results-table",
        help="name of the marked section of --out that the table replaces (default "
        "results-table); another name keeps a second study's table, and its plots "
        "(img/<section>_curves_<env>.png), beside the first",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> str:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.runs and args.analyses is None:
        parser.error("name a folder of runs, or --analyses FOLDER, or both")
    unknown = sorted(set(args.extractors or ()) - set(EXTRACTORS))
    if unknown:
        parser.error(
            f"unknown extractor(s) {', '.join(unknown)}; choose from {', '.join(EXTRACTORS)}"
        )
    unknown = sorted(set(args.tasks or ()) - set(TASKS))
    if unknown:
        parser.error(f"unknown task(s) {', '.join(unknown)}; choose from {', '.join(TASKS)}")
    if args.at_steps is not None and args.at_steps < 1:
        parser.error(f"--at-steps must be positive, got {args.at_steps}")
    img_dir = args.img_dir or args.out.parent / "img"
    least = max(args.min_steps, args.at_steps or 0)
    runs, skipped = [], []
    for root in args.runs:
        try:
            found, passed_over = find_runs(root, args.tag, args.extractors)
        except FileNotFoundError as err:
            parser.error(str(err))
        for run in found:
            if (args.tasks is not None and run.env not in args.tasks) or (
                args.seeds is not None and run.seed not in args.seeds
            ):
                continue
            if int(run.steps[-1]) >= least:
                runs.append(run if args.at_steps is None else up_to(run, args.at_steps))
            else:
                skipped.append(f"{run.path}: at step {int(run.steps[-1]):,} of {least:,}")
        skipped += passed_over
    runs, repeated = distinct_seeds(runs)
    skipped += repeated
    folders = ", ".join(map(str, args.runs))
    if not runs and args.analyses is None:
        reasons = "".join(f"; {line}" for line in skipped)
        parser.error(f"no run in {folders} has logged {args.tag}{reasons}")
    with writing(args.out, parser):  # one writer of --out at a time: sections are merged
        text = args.out.read_text() if args.out.is_file() else "# Results\n"
        prefix = "" if args.section == "results-table" else f"{args.section}_"
        curves = {env: img_dir / f"{prefix}curves_{env}.png" for env in _columns(runs)}
        for env, path in curves.items():
            plot_curves(path, env, runs)
        try:
            if runs:
                notes = [line for root in args.runs for line in study_note(root, args.section)]
                figure = img_dir / f"{prefix}aggregate.png"
                table = args.out.parent / f"{args.section}.csv"
                stats = statistics_lines(runs, figure, table, args.out)
                section = results_section(
                    runs, skipped, curves, args.out, args.tag, args.section, notes, args.at_steps,
                    stats, args.paper_rows or (),
                )  # fmt: skip
                text = replace_section(text, args.section, section)
                text = replace_section(text, PAPER_SECTION, paper_section())
            else:
                if args.runs:
                    print(f"no run in {folders} has logged {args.tag}: results table left as is")
            if args.analyses is not None:
                summaries = read_analyses(args.analyses)
                if not summaries:
                    parser.error(f"no experiments.analyze summary.json under {args.analyses}")
                text = replace_section(
                    text,
                    args.analyses_section,
                    representations_section(summaries, img_dir, args.out),
                )
        except ValueError as err:
            parser.error(f"{args.out}: {err}")
        with atomic_path(args.out) as tmp:
            tmp.write_text(text)
    if runs:
        print("\n".join(results_table(runs)))
    print(f"{len(runs)} runs; wrote {args.out} and {len(curves)} curve plots in {img_dir}")
    for line in skipped:
        print(f"skipped {line}")
    return text


if __name__ == "__main__":
    run_command(main, "python -m experiments.report")
