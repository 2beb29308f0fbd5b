"""The docs quote the generated tables' figures as the tables give them (`make docs-check`).

The rule. Every markdown table between ``<!-- NAME:start -->`` and ``<!-- NAME:end -->``
markers in docs/*.md (written by ``experiments.report``) whose first column is ``agent`` gives
facts: for its row label R (" (paper)" dropped) and column label C (", paper" dropped) the
cell's mean (its first number, bold or not), its median ("median N") and its "k of n
learned". Prose is README.md and docs/*.md outside the markers, code blocks and tables, split
into sentences. A sentence that names a row label and a column label of some table (whole
words; "hSFA online" is not also "hSFA") and quotes one of those figures in the tables' words,
"mean N", "median N" or "k of n ... learned" (an integer: the tables round to one), must give
a value that some generated table gives for a named row and column. Several tables share a
row and column (the same agent at other scales, and the paper's own cell), so any of them
passes; a figure none of them gives fails, with the sentence and the values it could have
been.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MARKERS = re.compile(r"<!-- ([\w-]+):start -->(.*?)<!-- \1:end -->", re.S)
NUMBER = r"\**(\d{1,3}(?:,\d{3})*|\d+)\**(?![.,]?\d)"
QUOTES = {
    "mean": re.compile(r"\bmeans?\b(?:[^\d.;:]{0,40}?)" + NUMBER),
    "median": re.compile(r"\bmedian\b(?:[^\d.;:]{0,20}?)" + NUMBER),
    "learned": re.compile(r"\b(\d+ of \d+)\b[^.;:\d]{0,30}?\blearn"),
}
Facts = dict[tuple[str, str], dict[str, set[str]]]


def _number(text: str) -> str:
    return text.replace(",", "")


def _cells(line: str) -> list[str]:
    return [cell.strip() for cell in line.strip().strip("|").split("|")]


def table_facts(markdown: str) -> Facts:
    """(row, column) -> {"mean"|"median"|"learned": values} from the marked tables."""
    facts: Facts = {}
    for _, body in MARKERS.findall(markdown):
        header: list[str] | None = None
        for line in body.splitlines():
            if not line.startswith("|"):
                header = None
                continue
            cells = _cells(line)
            if header is None:
                header = cells if cells[0] == "agent" else []
                continue
            if not header or set(line) <= set("|- "):
                continue
            row = cells[0].removesuffix(" (paper)")
            for column, cell in zip(header[1:], cells[1:], strict=True):
                figures = facts.setdefault((row, column.removesuffix(", paper")), {})
                first = re.search(r"\d[\d,]*", cell.replace("*", ""))
                if first and not cell.startswith("–"):
                    figures.setdefault("mean", set()).add(_number(first.group()))
                for kind in ("median", "learned"):
                    for value in QUOTES[kind].findall(cell):
                        figures.setdefault(kind, set()).add(_number(value))
    return facts


def prose_sentences(markdown: str) -> list[str]:
    """The text outside markers, code blocks and tables, one sentence per item."""
    text = MARKERS.sub("\n\n", markdown)
    text = re.sub(r"```.*?```", "\n\n", text, flags=re.S)
    paragraphs = re.split(r"\n\s*\n", text)
    sentences = []
    for paragraph in paragraphs:
        lines = [line for line in paragraph.splitlines() if not line.lstrip().startswith("|")]
        joined = " ".join(line.strip() for line in lines)
        sentences += [s for s in re.split(r"(?<=[.!?])\s+(?=[A-Z*(`\[])", joined) if s]
    return sentences


def _named(sentence: str, labels: set[str]) -> set[str]:
    """The labels the sentence names as whole words, longest first, each span used once."""
    found = set()
    for label in sorted(labels, key=len, reverse=True):
        pattern = re.compile(r"(?<![\w-])" + re.escape(label) + r"(?![\w-])")
        if pattern.search(sentence):
            found.add(label)
            sentence = pattern.sub(" ", sentence)
    return found


def mismatches(prose: str, facts: Facts) -> list[str]:
    """Each quoted figure of ``prose`` that no generated table gives for what it names."""
    rows = {row for row, _ in facts}
    columns = {column for _, column in facts}
    found = []
    for sentence in prose_sentences(prose):
        named_rows, named_columns = _named(sentence, rows), _named(sentence, columns)
        pairs = [(r, c) for r in named_rows for c in named_columns if (r, c) in facts]
        if not pairs:
            continue
        for kind, pattern in QUOTES.items():
            allowed = set().union(*(facts[pair].get(kind, set()) for pair in pairs))
            if not allowed:
                continue
            for value in map(_number, pattern.findall(sentence)):
                if value not in allowed:
                    found.append(
                        f"{kind} {value} for {sorted(pairs)}; the tables give "
                        f"{sorted(allowed)}: {sentence!r}"
                    )
    return found


TINY = """\
<!-- cell:start -->
| agent | StarMazeArm | StarMazeArm, paper |
| --- | --- | --- |
| hSFA | **117** (47, 695); median 52; IQM 53 [50, 162]; 9 of 10 learned | 69 (52, 82) |
| hSFA online | 63 (45, 80) | – |
<!-- cell:end -->
"""


def test_the_tiny_table_gives_its_facts():
    facts = table_facts(TINY)
    assert facts[("hSFA", "StarMazeArm")] == {
        "mean": {"117", "69"},
        "median": {"52"},
        "learned": {"9 of 10"},
    }
    assert facts[("hSFA online", "StarMazeArm")] == {"mean": {"63"}}


@pytest.mark.parametrize(
    "prose",
    [
        "On StarMazeArm hSFA ended at a mean of 117; 9 of 10 seeds learned (median 52).",
        "The paper's hSFA mean on StarMazeArm is 69.",
        "hSFA online ended StarMazeArm at a mean of 63, hSFA at 117.",
        "Its evaluation on StarMazeArm had a mean of 88.6 for hSFA.",  # not a table figure
        "A mean of 40 for NatureCNN on WallGap.",  # a row and column the tables do not have
        "```\nhSFA StarMazeArm mean 5\n```",  # code is not prose
    ],
)
def test_prose_that_quotes_the_table_passes(prose: str):
    assert mismatches(prose, table_facts(TINY)) == []


@pytest.mark.parametrize(
    "prose",
    [
        "On StarMazeArm hSFA ended at a mean of 120.",
        "With the defaults, 8 of 10 new hSFA seeds learned StarMazeArm.",
        "hSFA on StarMazeArm: median **41**.",
        "hSFA online ended StarMazeArm\nat a mean of 117.",  # hSFA's figure, not hSFA online's
    ],
)
def test_prose_with_another_figure_fails(prose: str):
    assert len(mismatches(prose, table_facts(TINY))) == 1


def _pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_docs_quote_the_generated_tables():
    facts: Facts = {}
    for page in _pages():
        for pair, figures in table_facts(page.read_text()).items():
            for kind, values in figures.items():
                facts.setdefault(pair, {}).setdefault(kind, set()).update(values)
    assert facts, "no generated table found in docs/*.md"
    found = [
        f"{page.relative_to(ROOT)}: {line}"
        for page in _pages()
        for line in mismatches(page.read_text(), facts)
    ]
    assert not found, "\n".join(found)


def test_the_generated_sections_are_what_their_records_give(tmp_path, monkeypatch):
    """``experiments.report --all`` (``make results``) leaves the docs and their CSVs as they
    are: every generated table is current with its committed records (the plots are not
    redrawn here)."""
    from experiments import report
    from experiments.sections import DOC_SECTIONS

    for folder in ("runs", "reports"):
        (tmp_path / folder).symlink_to(ROOT / folder)
    docs = {section.doc for section in DOC_SECTIONS}
    (tmp_path / "docs").mkdir()
    kept = {p.name for p in (ROOT / "docs").glob("*.csv")} | {Path(d).name for d in docs}
    for name in kept:
        (tmp_path / "docs" / name).write_bytes((ROOT / "docs" / name).read_bytes())
    monkeypatch.setattr(report, "plot_curves", lambda *args, **kwargs: None)
    monkeypatch.setattr(report, "aggregate_figure", lambda path, *args, **kwargs: path)
    monkeypatch.chdir(tmp_path)
    report.main(["--all"])
    stale = [n for n in sorted(kept) if (tmp_path / "docs" / n).read_text()
             != (ROOT / "docs" / n).read_text()]  # fmt: skip
    assert stale == [], f"regenerate them: python -m experiments.report --all ({stale})"


def test_the_paper_fast_section_is_written_as_its_study_writes_it(tmp_path):
    """The docs' paper-fast section and the study's report step (experiments.reproduce
    --scale paper-fast) table the same runs with the same options."""
    from experiments import report
    from experiments.sections import DOC_SECTIONS
    from experiments.study.plan import SCALES, plan

    section = next(s for s in DOC_SECTIONS if s.name == "paper-fast")
    parser = report.build_parser()
    docs = vars(parser.parse_args(shlex.split(section.command)[3:]))  # after "python -m x"
    step = plan(SCALES["paper-fast"])[-1].module_args()[1:]
    study = vars(parser.parse_args(step))
    assert {**docs, "out": None, "section": "paper-fast"} == {**study, "out": None}


def test_the_results_link_to_a_heading_of_the_analysis_page():
    from experiments.reporting.tables import ANALYSIS_ANCHOR, ANALYSIS_DOC

    headings = re.findall(r"^#+ (.+)$", (ROOT / ANALYSIS_DOC).read_text(), re.MULTILINE)
    anchors = {re.sub(r"[^\w\- ]", "", h.lower()).replace(" ", "-") for h in headings}
    assert ANALYSIS_ANCHOR in anchors
