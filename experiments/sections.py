"""The generated sections of the docs: which records fill each, with which report options.

Plain data (no heavy imports), the one list of them: ``python -m experiments.report --all``
(``make results``) rewrites every section whose records are in the checkout, and
tests/test_docs.py checks that doing so leaves the docs as they are.
"""

from __future__ import annotations

import glob
import shlex
from dataclasses import dataclass
from pathlib import Path

__all__ = ["DOC_SECTIONS", "DocSection"]


@dataclass(frozen=True)
class DocSection:
    """A marked section of ``doc`` (``<!-- name:start -->`` .. ``<!-- name:end -->``) written
    by ``experiments.report`` with ``options`` from the runs under ``runs`` (shell patterns),
    or for a section of read-outs alone from the ``experiments.analyze`` outputs under
    ``analyses``, or for a fine-tuning table from the ``experiments.hsfa_variants`` results
    that ``variants`` (a shell pattern) matches."""

    name: str
    doc: str
    runs: tuple[str, ...] = ()
    options: tuple[str, ...] = ()
    analyses: str | None = None
    variants: str | None = None

    def run_folders(self, root: Path = Path()) -> list[Path] | None:
        """The run folders under ``root``, or None if a pattern (or the analyses folder)
        matches nothing: the records are not in this checkout."""
        if self.analyses is not None and not (root / self.analyses).is_dir():
            return None
        if self.variants is not None and not glob.glob(str(root / self.variants)):
            return None
        folders = []
        for pattern in self.runs:
            found = sorted(glob.glob(str(root / pattern)))
            if not found:
                return None
            folders += [Path(path) for path in found]
        return folders

    @property
    def records(self) -> tuple[str, ...]:
        """What the section is written from: run patterns, analyses folder, variants files."""
        return (*self.runs, *filter(None, [self.analyses, self.variants]))

    def argv(self, root: Path = Path()) -> list[str]:
        """``experiments.report``'s arguments; ValueError if the records are missing."""
        folders = self.run_folders(root)
        if folders is None:
            missing = ", ".join(self.records)
            raise ValueError(f"the {self.name} section's records ({missing}) are missing")
        variants = sorted(glob.glob(str(root / self.variants))) if self.variants else []
        analyses = None if self.analyses is None else str(root / self.analyses)
        flags = self._flags(analyses, variants)
        return [*map(str, folders), *flags, "--out", str(root / self.doc)]

    @property
    def command(self) -> str:
        """The command line that writes the section, as the docs quote it (patterns as given)."""
        flags = self._flags(self.analyses, [self.variants] if self.variants else [])
        words = [*self.runs, *(f if "*" in f else shlex.quote(f) for f in flags), "--out", self.doc]
        return "python -m experiments.report " + " ".join(words)

    def _flags(self, analyses: str | None, variants: list[str]) -> list[str]:
        """The options after the run folders: which inputs, which section, ``options``."""
        if variants:
            return ["--variants", *variants, "--variants-section", self.name, *self.options]
        if not self.runs:
            return ["--analyses", analyses, "--analyses-section", self.name, *self.options]
        section = [] if self.name == "results-table" else ["--section", self.name]
        return [*section, *self.options]


DOC_SECTIONS: tuple[DocSection, ...] = (
    DocSection(
        "results-table",
        "docs/results.md",
        ("runs/medium",),
        (
            "--analyses",
            "reports",
            "--min-steps",
            "300000",
            "--extractors",
            "hsfa,naturecnn,customcnn,pca",
            "--tasks",
            "StarMazeArm,StarMazeRandom",
            "--seeds",
            "0,1,2",
        ),
    ),  # fmt: skip
    DocSection("reliability", "docs/results.md", ("runs/reliability",)),
    DocSection("starmaze-random", "docs/results.md", ("runs/starmaze_random",)),
    DocSection(
        "paper-fast",
        "docs/results.md",
        ("runs/paper_fast",),
        (
            "--readouts",
            "reports",
            "--extractors",
            "hsfa,naturecnn,customcnn,pca",
            "--tasks",
            "StarMazeArm,StarMazeRandom,WallGap,FourColoredRooms",
            "--seeds",
            "0,1,2",
            "--paper-steps",
            "--paper-rows",
            "hsfa,naturecnn,customcnn,pca",
        ),
    ),  # fmt: skip
    DocSection("schedule", "docs/results.md", ("runs/schedule",)),
    DocSection("finetuned", "docs/results.md", ("runs/finetuned",)),
    DocSection(
        "online",
        "docs/results.md",
        ("runs/medium",),
        (
            "--extractors",
            "hsfa-online,naturecnn-slow,hsfa,naturecnn",
            "--tasks",
            "StarMazeArm",
            "--seeds",
            "0,1",
            "--min-steps",
            "300000",
        ),
    ),  # fmt: skip
    DocSection(
        "options",
        "docs/results.md",
        ("runs/options", "runs/medium"),
        ("--at-steps", "150000", "--extractors", "hsfa-online,naturecnn-slow"),
    ),
    DocSection(
        "memory", "docs/results.md", ("runs/wallgap_memory/ppo", "runs/wallgap_memory/recurrent")
    ),
    DocSection("entropy", "docs/reliability.md", ("runs/reliability", "runs/reliability_ent0.01")),
    DocSection("arms", "docs/reliability.md", ("runs/arms/*",)),
    DocSection("online-seeds", "docs/reliability.md", ("runs/online",)),
    DocSection(
        "representations",
        "docs/analysis.md",
        options=("--img-dir", "docs/img"),
        analyses="reports/finetune",
    ),
    DocSection("finetune-sizes", "docs/analysis.md", variants="reports/finetune_sizes/*.json"),
)
