"""The random policy's episode lengths beside the paper's "Random" row.

The paper reports the mean episode length of 100 random agents per task, with the minimum and
maximum in brackets. ::

    python -m experiments.baselines [--episodes 100] [--seed 0] [--workers 1] [--env ID]
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import TYPE_CHECKING

from experiments.cli.interrupts import run_command
from experiments.registry import PAPER_TABLE, TASKS

if TYPE_CHECKING:  # importing envs opens an OpenGL context
    from envs.baselines import Baseline

__all__ = ["format_table", "main"]


def format_table(baselines: Sequence[Baseline]) -> str:
    """A Markdown table: measured mean (min, max) beside the paper's random row.

    Environments outside the paper's tasks show "-" in the paper's column.
    """
    paper_random = {TASKS[name].env_id: cell for name, cell in PAPER_TABLE["random"].items()}
    lines = [
        "| environment | random policy, measured | paper, random |",
        "| --- | --- | --- |",
    ]
    for b in baselines:
        paper = paper_random.get(b.env_id)
        paper_text = f"{paper[0]} ({paper[1]}, {paper[2]})" if paper else "-"
        lines.append(f"| {b.env_id} | {b.summary()} | {paper_text} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.baselines",
        description="Mean (min, max) episode length of a uniformly random policy on the "
        "paper's tasks, beside the paper's random row.",
    )
    parser.add_argument("--episodes", type=int, default=100, help="episodes per environment")
    parser.add_argument("--seed", type=int, default=0, help="episode i uses seed + i")
    parser.add_argument("--workers", type=int, default=1, help="processes")
    parser.add_argument(
        "--env",
        action="append",
        dest="env_ids",
        metavar="ID",
        help="environment id (repeatable; default: the paper's four tasks)",
    )
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be positive, got {args.episodes}")
    if args.workers < 1:
        parser.error(f"--workers must be positive, got {args.workers}")
    if not 0 <= args.seed <= 2**32 - args.episodes:
        parser.error(f"--seed must be in 0 .. 2**32 - --episodes, got {args.seed}")
    env_ids = args.env_ids or [task.env_id for task in TASKS.values()]
    import gymnasium as gym

    import envs  # opens an OpenGL context: after the checks above
    from envs.baselines import measure

    unknown = [i for i in env_ids if i not in gym.envs.registry]
    if unknown:
        parser.error(f"unknown environment(s) {unknown}; known: {', '.join(envs.ENV_IDS)}")
    print(f"random policy, {args.episodes} episodes per environment, seeds {args.seed}..")
    print(format_table(measure(env_ids, args.episodes, args.seed, args.workers)))


if __name__ == "__main__":
    run_command(main, "python -m experiments.baselines")
