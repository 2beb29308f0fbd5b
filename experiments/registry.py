"""The study's layouts, tasks and features extractors: the one table every command reads.

Plain data; importing it opens no OpenGL context and imports neither torch nor SB3, so a
scheduler or a report can read it anywhere::

    from experiments.registry import EXTRACTORS, LAYOUTS, TASKS

    TASKS["StarMazeArm"].env_id          # "MiniWorld-StarMazeArm-v0"
    TASKS["StarMazeArm"].layout.env_id   # "MiniWorld-StarMaze-v0": where hSFA's data comes from
    EXTRACTORS["hsfa"].fitted            # True: fitted on random-walk frames before training
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "DATASET_FREE",
    "EXTRACTORS",
    "FITTED",
    "PAPER_EXTRACTORS",
    "PAPER_FRAMES",
    "PAPER_TABLE",
    "LAYOUTS",
    "TASKS",
    "Extractor",
    "Layout",
    "Task",
    "default_model_path",
    "extractor_title",
    "layout_of",
    "layout_title",
    "parse_run_name",
    "recipe",
    "run_name",
    "short_name",
]


@dataclass(frozen=True)
class Layout:
    """A maze of the paper.

    Attributes:
        name: file-name form ("starmaze"): data/<name>_train.npz, models/<name>_hsfa.pt.
        title: as the paper writes it ("StarMaze").
        env_id: its target-free environment, in which random-walk data is collected and on
            whose frames hSFA and PCA are fitted and analysed.
    """

    name: str
    title: str
    env_id: str

    def data_file(self, part: str) -> str:
        """The random-walk data set's file name: ``starmaze_train.npz`` (``part``: train/test)."""
        return f"{self.name}_{part}.npz"

    def model_file(self, extractor: str) -> str:
        """A fitted model's file name: ``starmaze_hsfa.pt``."""
        return f"{self.name}_{extractor}.pt"


@dataclass(frozen=True)
class Task:
    """A column of the paper's results table.

    Attributes:
        name: short form ("StarMazeArm"), as in run names and tables.
        layout: the maze it is set in.
        paper_steps: PPO environment steps the paper trained for.
        learned_at: a run whose final training mean episode length is at most this learned
            the task (:meth:`verdict`).
        collapsed_at: one whose final mean is at least this collapsed: it ends at or near the
            episode limit, no better than a random policy.
    """

    name: str
    layout: Layout
    paper_steps: int
    learned_at: float
    collapsed_at: float

    def verdict(self, final_mean: float, trained_steps: int | None = None, n_envs: int = 1) -> str:
        """ "learned", "collapsed" or "partly" for a run's final training mean; "too short"
        when ``trained_steps`` in ``n_envs`` environments did not give each environment one
        episode's limit of steps (:attr:`episode_limit`): its mean is then of the episodes
        that happened to end early."""
        if trained_steps is not None and trained_steps < n_envs * self.episode_limit:
            return "too short"
        if final_mean <= self.learned_at:
            return "learned"
        return "collapsed" if final_mean >= self.collapsed_at else "partly"

    @property
    def env_id(self) -> str:
        return f"MiniWorld-{self.name}-v0"

    @property
    def episode_limit(self) -> int:
        """The steps after which an episode is cut off (truncated)."""
        from envs.registration import MAX_EPISODE_STEPS  # imported here: this module is light

        return MAX_EPISODE_STEPS[self.layout.name]


@dataclass(frozen=True)
class Extractor:
    """A features extractor the study compares.

    Attributes:
        name: the ``--extractor`` value (``agents.make_ppo`` builds it).
        title: as tables write it ("hSFA").
        fitted: fitted on a layout's random-walk frames before PPO (hSFA, PCA) rather than
            trained by PPO (the CNNs) or learnt while it trains (online hSFA); fitted ones
            run PPO on precomputed features.
        paper: one of the paper's four rows (the study's scales train these).
        network: the kind of network that computes its features, for the analysis ("hsfa"
            for the online hSFA, "naturecnn" for NatureCNN with the slowness loss);
            "" for its own name.
        mlp_policy: PPO trains only an MLP on features computed outside the policy (the
            fitted ones on the fast path, the online hSFA), so the training process needs
            one thread.
        fit_on_gpu: its fit gains from a GPU where the study has one.
        analyze_per_layer: ``experiments.analyze`` reads heading from every layer of its
            features too (``--per-layer``; an hSFA's).
        analyze_agent: the study analyses the features of its best trained agent (for the
            fitted ones it analyses the fitted model).

    Its behaviour (options, wrappers, policy, what it saves) is its recipe's:
    :func:`recipe`.
    """

    name: str
    title: str
    fitted: bool
    paper: bool = True
    network: str = ""
    mlp_policy: bool = False
    fit_on_gpu: bool = False
    analyze_per_layer: bool = False
    analyze_agent: bool = False

    @property
    def architecture(self) -> str:
        return self.network or self.name


LAYOUTS = {
    layout.name: layout
    for layout in (
        Layout("starmaze", "StarMaze", "MiniWorld-StarMaze-v0"),
        Layout("wallgap", "WallGap", "MiniWorld-WallGapEmpty-v0"),
        Layout("fourcoloredrooms", "FourColoredRooms", "MiniWorld-FourColoredRoomsEmpty-v0"),
    )
}
#: in the paper's column order
TASKS = {
    task.name: task
    for task in (
        # learned: StarMazeArm at most about twice the paper's hSFA mean (69); the others
        # well under the random policy's mean (PAPER_TABLE). collapsed: two thirds of the
        # 1,500-step limit on StarMaze, within a few percent of the limit elsewhere
        Task("StarMazeArm", LAYOUTS["starmaze"], 1_000_000, learned_at=150, collapsed_at=1000),
        Task("StarMazeRandom", LAYOUTS["starmaze"], 2_000_000, learned_at=450, collapsed_at=1000),
        Task("WallGap", LAYOUTS["wallgap"], 2_000_000, learned_at=200, collapsed_at=290),
        Task(
            "FourColoredRooms",
            LAYOUTS["fourcoloredrooms"],
            2_000_000,
            learned_at=200,
            collapsed_at=245,
        ),
    )
}
#: in the paper's row order
EXTRACTORS = {
    extractor.name: extractor
    for extractor in (
        Extractor(
            "hsfa", "hSFA", fitted=True, mlp_policy=True, fit_on_gpu=True,
            analyze_per_layer=True,
        ),
        Extractor("naturecnn", "NatureCNN", fitted=False, analyze_agent=True),
        Extractor("customcnn", "CustomCNN", fitted=False),
        Extractor("pca", "PCA", fitted=True, mlp_policy=True),
        # without a dataset: hSFA fitted on the agent's own frames as it trains, and NatureCNN
        # trained with an auxiliary slowness loss
        Extractor(
            "hsfa-online", "hSFA online", fitted=False, paper=False, network="hsfa",
            mlp_policy=True, analyze_agent=True,
        ),
        Extractor(
            "naturecnn-slow", "NatureCNN + slowness", fitted=False, paper=False,
            network="naturecnn",
        ),
    )
}  # fmt: skip
FITTED = tuple(name for name, e in EXTRACTORS.items() if e.fitted)
PAPER_EXTRACTORS = tuple(name for name, e in EXTRACTORS.items() if e.paper)
#: the extractors beyond the paper's, which learn without a dataset
DATASET_FREE = tuple(name for name, e in EXTRACTORS.items() if not e.paper and not e.fitted)
#: frames of the paper's random-walk data set of each layout (training and test set alike)
PAPER_FRAMES = 80_000

# Lange et al., Table "results" (tab:results; also /work/shared/specs/environments.md): mean
# episode length at the end of training as (mean, min, max) over 5 seeds; "random" is 100
# random agents, "optimal" the mean of 10 human trials with a top view (no min/max given).
PAPER_TABLE: dict[str, dict[str, tuple[float, float | None, float | None]]] = {
    "hsfa": {
        "StarMazeArm": (69, 52, 82),
        "StarMazeRandom": (147, 92, 227),
        "WallGap": (277, 184, 300),
        "FourColoredRooms": (232, 225, 239),
    },
    "naturecnn": {
        "StarMazeArm": (415, 270, 592),
        "StarMazeRandom": (309, 226, 430),
        "WallGap": (266, 233, 300),
        "FourColoredRooms": (187, 178, 201),
    },
    "customcnn": {
        "StarMazeArm": (652, 288, 1487),
        "StarMazeRandom": (364, 194, 443),
        "WallGap": (300, 299, 300),
        "FourColoredRooms": (237, 211, 250),
    },
    "pca": {
        "StarMazeArm": (773, 621, 1069),
        "StarMazeRandom": (1005, 911, 1099),
        "WallGap": (179, 168, 191),
        "FourColoredRooms": (222, 212, 233),
    },
    "random": {
        "StarMazeArm": (1134, 53, 1500),
        "StarMazeRandom": (1073, 1, 1500),
        "WallGap": (300, 300, 300),
        "FourColoredRooms": (231, 9, 250),
    },
    "optimal": {
        "StarMazeArm": (36, None, None),
        "StarMazeRandom": (16, None, None),
        "WallGap": (76, None, None),
        "FourColoredRooms": (53, None, None),
    },
}


def short_name(env_id: str) -> str:
    """ "MiniWorld-StarMazeArm-v0" -> "StarMazeArm"; a short name is returned as it is."""
    return re.sub(r"-v\d+$", "", env_id.removeprefix("MiniWorld-"))


def extractor_title(name: str) -> str:
    """ "hsfa" -> "hSFA"; an unknown name is returned as it is."""
    return EXTRACTORS[name].title if name in EXTRACTORS else name


def layout_title(name: str | None) -> str:
    """ "starmaze" -> "StarMaze"; an unknown name is returned as it is ("?" for None)."""
    if name is None:
        return "?"
    return LAYOUTS[name].title if name in LAYOUTS else name


def layout_of(*names: str | None) -> Layout | None:
    """The layout the first recognisable file or environment name refers to, or None.

    ``layout_of("MiniWorld-StarMazeArm-v0")``, ``layout_of("data/starmaze_test.npz")`` and
    ``layout_of("MiniWorld-WallGapEmpty-v0")`` all name a layout; ``None`` entries are skipped.
    """
    for name in names:
        if name is None:
            continue
        key = re.sub(r"[^a-z]", "", Path(name).name.lower().removeprefix("miniworld-"))
        for layout in LAYOUTS.values():
            if key.startswith(layout.name):
                return layout
    return None


def default_model_path(env_id: str, extractor: str) -> Path:
    """Where ``make`` and the study keep a layout's fitted model: models/starmaze_hsfa.pt."""
    layout = layout_of(env_id) or Layout(short_name(env_id).lower(), "", env_id)
    return Path("models") / layout.model_file(extractor)


def run_name(task: str, extractor: str, seed: int) -> str:
    """A run directory's name: ``StarMazeArm_hsfa_s0`` (``task`` short or a gymnasium id)."""
    return f"{short_name(task)}_{extractor}_s{seed}"


_RUN_NAME = re.compile(r"^(?P<task>.+)_(?P<extractor>[a-z0-9-]+)_s(?P<seed>\d+)$")


def parse_run_name(name: str) -> tuple[str, str, int] | None:
    """The inverse of :func:`run_name`: ``"StarMazeArm_hsfa_s0"`` -> ``("StarMazeArm", "hsfa",
    0)``; None for a name of another form."""
    match = _RUN_NAME.match(name)
    if match is None:
        return None
    return short_name(match["task"]), match["extractor"], int(match["seed"])


def recipe(extractor: str) -> Any:
    """The :class:`agents.Recipe` of an extractor kind (imports agents, and so torch and SB3,
    on first use); ValueError naming the kinds for an unknown one."""
    from agents import RECIPES

    if extractor not in RECIPES:
        raise ValueError(f"unknown extractor {extractor!r}; choose one of {', '.join(RECIPES)}")
    return RECIPES[extractor]
