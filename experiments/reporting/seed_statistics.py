"""The report's statistics over seeds (:mod:`experiments.reporting.statistics`), as markdown,
a figure and a CSV file.

Every function takes the final training lengths grouped by cell, ``{(task, agent): (n,)}``,
with the agent as the report names it (``"hsfa"``, ``"pca"``, ``"hsfa, paper-exact"``, ...).
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from experiments.registry import PAPER_TABLE
from experiments.reporting.statistics import (
    improvement_ci,
    iqm,
    normalised_score,
    performance_profile,
    probability_of_improvement,
    stratified_bootstrap_ci,
)
from torch_sfa.io import atomic_path

__all__ = ["aggregate_figure", "improvement_table", "iqm_text", "runs_csv"]

Cells = Mapping[tuple[str, str], np.ndarray]
REFERENCE = "hsfa"  # the probability of improvement is that of hSFA's rows (any variant)


def iqm_text(lengths: np.ndarray) -> str:
    """ "IQM 70 [55, 80]": the cell's interquartile mean with its 95 % bootstrap interval."""
    low, high = stratified_bootstrap_ci([lengths])
    return f"IQM {iqm(lengths):.0f} [{low:.0f}, {high:.0f}]"


def improvement_table(cells: Cells, name: Callable[[str], str]) -> list[str]:
    """For each hSFA row and each agent of another extractor, the probability that a run of
    hSFA ends shorter than a run of the other, per task and over the tasks both ran, with
    95 % bootstrap intervals; [] where no such pair shares a task."""
    agents = sorted({agent for _, agent in cells})
    references = [a for a in agents if a.split(", ")[0] == REFERENCE]
    tasks = sorted({env for env, agent in cells if agent in references})
    rows = []
    for ref in references:
        for other in (a for a in agents if a not in references):
            both = [e for e in tasks if (e, ref) in cells and (e, other) in cells]
            if not both:
                continue
            row = [f"{name(ref)} vs {name(other)}"]
            for env in tasks:
                pair = [cells.get((env, ref))], [cells.get((env, other))]
                row.append(_probability(*pair) if env in both else "–")
            row.append(_probability([cells[e, ref] for e in both], [cells[e, other] for e in both]))
            rows.append(row)
    if not rows:
        return []
    header = ["P(hSFA's run ends shorter)", *tasks, "all tasks both ran"]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def _probability(x: list[np.ndarray], y: list[np.ndarray]) -> str:
    low, high = improvement_ci(x, y)
    return f"{probability_of_improvement(x, y):.2f} [{low:.2f}, {high:.2f}]"


def _task_score(env: str, lengths: np.ndarray) -> np.ndarray | None:
    """``lengths`` on ``env`` as normalised scores by the paper's random and optimal means;
    None for a task outside the paper's table."""
    if env not in PAPER_TABLE["random"] or env not in PAPER_TABLE["optimal"]:
        return None
    return normalised_score(lengths, PAPER_TABLE["random"][env][0], PAPER_TABLE["optimal"][env][0])


def _normalised(cells: Cells) -> dict[str, list[np.ndarray]]:
    """Each agent's normalised scores, one array per task of the paper's table."""
    scores: dict[str, list[np.ndarray]] = {}
    for (env, agent), lengths in sorted(cells.items()):
        score = _task_score(env, lengths)
        if score is not None:
            scores.setdefault(agent, []).append(score)
    return scores


def aggregate_figure(path: Path, cells: Cells, name: Callable[[str], str]) -> Path | None:
    """Left: each agent's IQM of normalised scores over all its runs of the tasks it ran,
    with a 95 % stratified bootstrap interval; right: the performance profiles, in the colour
    of the agent's name. None without runs."""
    scores = _normalised(cells)
    if not scores:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    agents = sorted(scores, key=lambda a: -iqm(np.concatenate(scores[a])))
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 0.5 * len(agents) + 2.5))
    for i, agent in enumerate(agents):
        low, high = stratified_bootstrap_ci(scores[agent])
        left.plot([low, high], [i, i], lw=6, alpha=0.4, color=f"C{i}")
        left.plot([iqm(np.concatenate(scores[agent]))], [i], "|", ms=14, mew=2, color=f"C{i}")
    left.set_yticks(range(len(agents)), [name(a) for a in agents])
    for i, label in enumerate(left.get_yticklabels()):  # the colour of the agent's profile
        label.set_color(f"C{i}")
    left.set_xlabel("IQM of normalised score (0 random, 1 optimal), 95 % CI")
    thresholds = np.linspace(-0.25, 1.0, 126)
    for i, agent in enumerate(agents):
        profile = performance_profile(np.concatenate(scores[agent]), thresholds)
        right.plot(thresholds, profile, color=f"C{i}", label=name(agent))
    right.set_xlabel("normalised score threshold")
    right.set_ylabel("share of runs above it")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def runs_csv(path: Path, runs: list[tuple[str, str, int, int, float]]) -> Path:
    """The runs' numbers for other statistics: task, agent, seed, steps, final length and
    normalised score (empty for a task outside the paper's table)."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["task", "agent", "seed", "steps", "final_length", "normalised_score"])
        for env, agent, seed, steps, final in runs:
            score = _task_score(env, np.array(final))
            text = "" if score is None else f"{float(score):.4f}"
            writer.writerow([env, agent, seed, steps, f"{final:.2f}", text])
    return path
