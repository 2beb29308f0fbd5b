"""The paper's results table and training curves, from the TensorBoard logs of every run.

    python -m experiments.report runs/ --out docs/results.md
    python -m experiments.report runs/ --analyses reports/ --out docs/results.md
    python -m experiments.report runs/ runs/reduced/ --out docs/results.md   # several folders
    python -m experiments.report --all     # every section of docs/ from its records (make results)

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
feature maps are copied beside the curves. ``--all`` writes each section that
``experiments.sections`` lists (the docs' own) with that section's folders and options.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from experiments.cli.interrupts import run_command
from experiments.cli.options import output_file, output_folder
from experiments.registry import EXTRACTORS, TASKS
from experiments.reporting import tables
from experiments.reporting.figures import plot_curves, seed_band
from experiments.reporting.records import (
    AnalysisSummary,
    Evaluation,
    FinetuneComparison,
    StudyRecord,
)
from experiments.reporting.seed_statistics import aggregate_figure, runs_csv
from experiments.reporting.tables import (
    PAPER_SECTION,
    Analysis,
    RunFacts,
    agent_name,
    paper_section,
    replace_section,
    results_section,
    results_table,
    seeds_note,
    statistics_lines,
)
from experiments.runs.files import (
    TAG,
    Run,
    RunFiles,
    analysis_summary,
    claim_run,
    find_runs,
    read_scalars,
    writing,
)
from experiments.sections import DOC_SECTIONS
from torch_sfa.io import atomic_path

__all__ = [
    "REPORTS",
    "Run",
    "find_runs",
    "image_name",
    "read_analyses",
    "read_scalars",
    "replace_section",
    "results_table",
    "runs_table",
    "seed_band",
    "seeds_note",
    "main",
]

#: the project's folder of experiments.analyze outputs: images of analyses under it are named
#: by their path inside it (those directly in it by their folder's name)
REPORTS = Path("reports")


def run_facts(run: Run) -> RunFacts:
    """What the runs table shows of ``run`` besides its curve: its evaluation.json, whether
    that is of a checkpoint it trained on from, its rewarded episodes, whether it trains now."""
    files = RunFiles(run.path)
    evaluation: Evaluation | str | None = None
    of_checkpoint = False
    if files.evaluation.is_file():
        try:
            evaluation = Evaluation.read(files.evaluation)
            steps = evaluation.agent_steps
            of_checkpoint = evaluation.agent_file == files.checkpoint.name and (
                not files.final.is_file() or steps is None or steps < files.trained_steps()
            )
        except ValueError:
            evaluation = files.evaluation.name
    try:
        kept = files.read_curve().get("diagnostics", {})
        rewarded = float(kept["diagnostics/rewarded_episodes"]["values"][-1])
    except (ValueError, KeyError, IndexError, TypeError):
        rewarded = None
    in_training = claim_run(run.path).holder() is not None
    return RunFacts(evaluation, of_checkpoint, rewarded, in_training)


def runs_table(runs: Sequence[Run], tag: str = TAG, evaluations: bool = True) -> list[str]:
    """:func:`experiments.reporting.tables.runs_table` of ``runs``, with what their folders hold."""
    return tables.runs_table(runs, {r.path: run_facts(r) for r in runs}, tag, evaluations)


def beside_results(runs: Sequence[Run], facts: dict[Path, RunFacts], readouts: Path | None,
                   out: Path) -> list[list[str]]:  # fmt: skip
    """The tables under the results table: each task's layout's read-outs from the analyses
    in ``readouts`` (None: not asked for), and where failed evaluation episodes ended."""
    analyses = [] if readouts is None else read_analyses(readouts)
    if readouts is not None and not analyses:
        raise ValueError(f"--readouts {readouts}: no experiments.analyze summary.json in it")
    return [
        tables.readouts_lines(runs, analyses, out),
        tables.limit_episodes_lines(runs, facts),
    ]


def study_records(root: Path) -> list[StudyRecord | ValueError]:
    """The ``study-<scale>.json`` records in ``root`` (``experiments.reproduce``'s), each read
    or the error reading it raised, by file name."""
    records: list[StudyRecord | ValueError] = []
    for path in sorted(root.glob("study*.json")):
        try:
            records.append(StudyRecord.read(path))
        except ValueError as err:
            records.append(err)
    return records


def image_name(folder: Path, root: Path, kind: str = "feature_maps") -> str:
    """The file name in the document's images of an analysis folder's ``kind`` figure: the
    folder's path inside :data:`REPORTS` where it lies there, else inside ``root`` (the
    ``--analyses`` folder), its parts joined by ``_``: reports/starmaze_hsfa ->
    starmaze_hsfa_feature_maps.png, reports/finetune/starmaze_hsfa ->
    finetune_starmaze_hsfa_feature_maps.png, so no two analyses write one image."""
    folder = folder.resolve()
    for base in (REPORTS.resolve(), root.resolve()):
        if folder.is_relative_to(base) and folder != base:
            return "_".join(folder.relative_to(base).parts) + f"_{kind}.png"
    return f"{folder.name}_{kind}.png"


def read_analyses(root: Path, img_dir: Path | None = None) -> list[Analysis]:
    """Every ``experiments.analyze`` output folder directly in ``root`` with its summary
    (ValueError naming a damaged one); with ``img_dir``, each feature map is copied there
    (:func:`image_name`)."""
    analyses = []
    for path in sorted(analysis_summary(folder) for folder in root.iterdir()):
        if not path.is_file():
            continue
        summary = AnalysisSummary.read(path)
        source = path.parent / summary.figures.get("feature_maps", "feature_maps.png")
        image = None
        if img_dir is not None and source.is_file():
            image = img_dir / image_name(path.parent, root)
            with atomic_path(image) as tmp:
                shutil.copyfile(source, tmp)
        analyses.append(Analysis(path.parent, summary, image))
    return analyses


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
        "--variants",
        type=Path,
        nargs="+",
        default=None,
        metavar="FILE",
        help="experiments.hsfa_variants --finetune results: the closed-form against fine-tuned "
        "table, into the --variants-section section",
    )
    parser.add_argument(
        "--variants-section",
        default="finetune-sizes",
        help="name of the marked section the --variants table replaces (default finetune-sizes)",
    )
    parser.add_argument(
        "--analyses-section",
        default="representations",
        help="name of the marked section the --analyses tables replace (default representations)",
    )
    parser.add_argument("--tag", default=TAG, help=f"scalar to report (default {TAG})")
    _add_selection(parser)
    parser.add_argument(
        "--all",
        action="store_true",
        help="rewrite the docs' generated sections (experiments.sections; with --section, that "
        "one) from the records they are made of; run it in the project's root (make results)",
    )
    parser.add_argument(
        "--section",
        default=None,
        help="name of the marked section of --out that the table replaces (default "
        "results-table); another name keeps a second study's table, and its plots "
        "(img/<section>_curves_<env>.png), beside the first",
    )
    return parser


def _add_selection(parser: argparse.ArgumentParser) -> None:
    """The options that choose which runs (and which part of their curves) are tabled."""
    parser.add_argument(
        "--min-steps",
        type=int,
        default=0,
        help="leave out (and list) runs that have not reached this many steps yet",
    )
    lengths = ", ".join(f"{t.paper_steps:,} on {name}" for name, t in TASKS.items())
    parser.add_argument(
        "--paper-steps",
        action="store_true",
        help=f"leave out (and list) runs that have not reached their task's length in the "
        f"paper ({lengths}) yet",
    )
    parser.add_argument(
        "--readouts",
        type=Path,
        default=None,
        metavar="FOLDER",
        help="folder of experiments.analyze outputs: under the results table, each task's "
        "layout's heading and position read-outs of the fitted models (a table, linked to "
        "docs/analysis.md), without writing the representations section",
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


def _check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """``parser.error`` for options that name nothing to report or unknown names."""
    if not args.runs and args.analyses is None and not args.variants:
        parser.error("name a folder of runs, or --analyses FOLDER, or --variants FILE")
    unknown = sorted((set(args.extractors or ()) | set(args.paper_rows or ())) - set(EXTRACTORS))
    if unknown:
        parser.error(
            f"unknown extractor(s) {', '.join(unknown)}; choose from {', '.join(EXTRACTORS)}"
        )
    unknown = sorted(set(args.tasks or ()) - set(TASKS))
    if unknown:
        parser.error(f"unknown task(s) {', '.join(unknown)}; choose from {', '.join(TASKS)}")
    if args.at_steps is not None and args.at_steps < 1:
        parser.error(f"--at-steps must be positive, got {args.at_steps}")
    for flag, folder in (("--analyses", args.analyses), ("--readouts", args.readouts)):
        if folder is not None and not folder.is_dir():
            parser.error(f"{flag} {folder}: no such folder (experiments.analyze --out's)")


def _read_runs(
    parser: argparse.ArgumentParser, args: argparse.Namespace
) -> tuple[list[Run], list[str]]:
    """The runs to table (one per task, agent and seed; cut at ``--at-steps``) and a line
    for each run left out."""
    least = max(args.min_steps, args.at_steps or 0)
    runs, skipped, present, unlogged, longest = [], [], [], [], 0
    for root in args.runs:
        try:
            found, passed_over = find_runs(root, args.tag, args.extractors)
        except FileNotFoundError as err:
            parser.error(str(err))
        present += found
        unlogged += passed_over
        for run in found:
            if (args.tasks is not None and run.env not in args.tasks) or (
                args.seeds is not None and run.seed not in args.seeds
            ):
                continue
            wanted = max(least, _paper_steps(run) if args.paper_steps else 0)
            if int(run.steps[-1]) >= wanted:
                runs.append(run if args.at_steps is None else up_to(run, args.at_steps))
            else:
                skipped.append(f"{run.path}: at step {int(run.steps[-1]):,} of {wanted:,}")
                longest = max(longest, int(run.steps[-1]))
    if present and not runs and not skipped:
        tasks = ", ".join(sorted({r.env for r in present}))
        seeds = ", ".join(map(str, sorted({r.seed for r in present})))
        more = f"; {len(unlogged)} more have logged nothing yet" if unlogged else ""
        parser.error(
            f"none of the {len(present)} logged runs matches --tasks / --seeds; they have "
            f"tasks {tasks} and seeds {seeds}{more}"
        )
    if skipped and not runs:
        if args.paper_steps:
            parser.error(
                f"no run has reached its task's length in the paper yet (the longest has "
                f"{longest:,} steps): leave out --paper-steps to table them as they are"
            )
        flag = "--at-steps" if (args.at_steps or 0) > args.min_steps else "--min-steps"
        parser.error(
            f"no run reaches {flag} {least:,} (the longest has {longest:,} steps): lower {flag}"
        )
    skipped += unlogged
    runs, repeated = tables.distinct_seeds(runs)
    return runs, skipped + repeated


def _runs_sections(
    text: str,
    args: argparse.Namespace,
    runs: list[Run],
    skipped: list[str],
    img_dir: Path,
    command: str,
) -> tuple[str, dict[str, Path]]:
    """``text`` with the runs' table section (and the paper's) replaced, and the curve plots
    drawn, by task; the statistics' figure and CSV written."""
    prefix = "" if args.section == "results-table" else f"{args.section}_"
    curves = {env: img_dir / f"{prefix}curves_{env}.png" for env in tables.task_columns(runs)}
    for env, path in curves.items():
        plot_curves(path, env, runs)
    if not runs:
        return text, curves
    notes = [
        line for root in args.runs for line in tables.study_note(study_records(root), args.section)
    ]
    csv = args.out.parent / f"{args.section}.csv"
    runs_csv(csv, tables.csv_rows(runs))
    cells = tables.final_lengths(runs)
    figure = img_dir / f"{prefix}aggregate.png"
    drawn = aggregate_figure(figure, cells, agent_name) if len(cells) > 1 else None
    stats = statistics_lines(runs, drawn, csv, args.out)
    facts = {r.path: run_facts(r) for r in runs}
    evaluated = args.at_steps is None  # runs cut short: their evaluations are of others
    section = results_section(
        runs, skipped, curves, args.out, args.tag, args.section, notes, args.at_steps, stats,
        args.paper_rows or (), tables.runs_table(runs, facts, args.tag, evaluated), command,
        beside_results(runs, facts if evaluated else {}, args.readouts, args.out),
        args.tasks or (),
    )  # fmt: skip
    text = replace_section(text, args.section, section)
    return replace_section(text, PAPER_SECTION, paper_section()), curves


def main(argv: Sequence[str] | None = None) -> str:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    if args.all:
        return write_all_sections(parser, args)
    _check_args(parser, args)
    args.section = args.section or "results-table"
    return _report(parser, args, "python -m experiments.report " + shlex.join(argv))


def write_all_sections(parser: argparse.ArgumentParser, args: argparse.Namespace) -> str:
    """Every section of :data:`DOC_SECTIONS` whose records are here, rewritten from them."""
    if args.runs or args.analyses is not None or args.readouts is not None or args.variants:
        parser.error("--all writes the sections from their own records: name no folders")
    chosen = [s for s in DOC_SECTIONS if args.section in (None, s.name)]
    if not chosen:
        names = ", ".join(s.name for s in DOC_SECTIONS)
        parser.error(f"--all --section {args.section}: no such section (the docs': {names})")
    absent = sorted({s.doc for s in chosen if not Path(s.doc).is_file()})
    if absent:
        parser.error(
            f"--all rewrites the project's docs, and {', '.join(absent)} "
            f"{'is' if len(absent) == 1 else 'are'} not here: run it in the project's root"
        )
    texts = []
    for section in chosen:
        if section.run_folders() is None:
            missing = ", ".join(section.records)
            print(f"{section.doc} {section.name}: left as is ({missing} missing)")
            continue
        print(f"{section.doc} {section.name}: {section.command}")
        section_args = parser.parse_args(section.argv())
        _check_args(parser, section_args)
        section_args.section = section.name
        texts.append(_report(parser, section_args, section.command))
    return "\n".join(texts)


def _variants_section(args: argparse.Namespace, command: str) -> str:
    """The fine-tuning table of the ``--variants`` files; ValueError naming a file that is
    missing, damaged or holds no fine-tuned row."""
    rows = []
    for path in args.variants:
        if not path.is_file():
            raise ValueError(f"--variants {path}: no such file (experiments.hsfa_variants --out)")
        found = FinetuneComparison.read_all(path)
        if not found:
            raise ValueError(f"{path} holds no experiments.hsfa_variants --finetune row")
        rows += found
    return tables.finetune_section(rows, command)


def _paper_steps(run: Run) -> int:
    """The steps the paper trained ``run``'s task for (0: a task outside its table)."""
    return TASKS[run.env].paper_steps if run.env in TASKS else 0


def _report(parser: argparse.ArgumentParser, args: argparse.Namespace, command: str) -> str:
    """Writes the sections that ``args`` name into ``args.out``; its new text."""
    img_dir = args.img_dir or args.out.parent / "img"
    runs, skipped = _read_runs(parser, args)
    folders = ", ".join(map(str, args.runs))
    if not runs and args.analyses is None and not args.variants:
        reasons = "".join(f"; {line}" for line in skipped)
        parser.error(f"no run in {folders} has logged {args.tag}{reasons}")
    with writing(args.out, parser):  # one writer of --out at a time: sections are merged
        text = args.out.read_text() if args.out.is_file() else "# Results\n"
        try:
            text, curves = _runs_sections(text, args, runs, skipped, img_dir, command)
            if not runs and args.runs:
                print(f"no run in {folders} has logged {args.tag}: results table left as is")
            if args.variants:
                text = replace_section(
                    text, args.variants_section, _variants_section(args, command)
                )
            if args.analyses is not None:
                analyses = read_analyses(args.analyses, img_dir)
                if not analyses:
                    parser.error(f"no experiments.analyze summary.json under {args.analyses}")
                section = tables.representations_section(analyses, args.out, command)
                text = replace_section(text, args.analyses_section, section)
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
