"""Hyperparameters for the RL Baselines3 Zoo (``rl_zoo3``): PPO as the paper trained it.

One module per extractor kind, each covering the paper's four tasks (a zoo ``-conf`` module
holds one entry per environment id)::

    python -m rl_zoo3.train --algo ppo --env MiniWorld-StarMazeArm-v0 --gym-packages envs \\
        -conf experiments.zoo -f logs/             # hSFA; also experiments.zoo.hsfa
    ... -conf experiments.zoo.pca | experiments.zoo.naturecnn | experiments.zoo.customcnn
    python -m rl_zoo3.enjoy --algo ppo --env MiniWorld-StarMazeArm-v0 --gym-packages envs \\
        -f logs/ --no-render -n 200

Each entry is what :func:`agents.make_ppo` builds for one environment (the paper's setting:
n_steps 128, batch 128, learning rate 2.5e-4, entropy 0.01, clip 0.1, advantages normalised,
Adam eps 1e-5, fused) with the extractor given as a class by its recipe, for the task's
length in the paper. The fitted hSFA or PCA of a task's layout is read from
``models/<layout>_<extractor>.pt`` under the current directory, or under the folder
:data:`MODELS_ENV` names; a missing one is reported, with the commands that fit it, when the
zoo reads the entry.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from experiments.registry import (
    PAPER_EXTRACTORS,
    PAPER_FRAMES,
    TASKS,
    default_model_path,
)
from experiments.registry import recipe as recipe_of

__all__ = ["MODELS_ENV", "ZooHyperparams", "hyperparameters", "hyperparams", "model_file"]

#: the environment variable naming the folder of fitted models (default: ./models)
MODELS_ENV = "TORCH_SFA_MODELS"


def model_file(env_id: str, extractor: str) -> Path:
    """Where the zoo's entries look for a fitted model: ``models/starmaze_hsfa.pt`` under the
    current directory, or the same file name in the folder ``$TORCH_SFA_MODELS``."""
    default = default_model_path(env_id, extractor)
    folder = os.environ.get(MODELS_ENV)
    return (Path(folder) / default.name if folder else default).absolute()


class ZooHyperparams(Mapping):
    """The zoo's entries of one extractor kind, ``{env id: hyperparameters}``, built when the
    zoo reads one: a fresh dict each time (the zoo edits it), its model file checked then."""

    def __init__(self, extractor: str) -> None:
        if extractor not in PAPER_EXTRACTORS:
            raise ValueError(f"no zoo entries for {extractor!r}: one of {PAPER_EXTRACTORS}")
        self.extractor = extractor
        self._tasks = {task.env_id: task for task in TASKS.values()}

    def __iter__(self) -> Iterator[str]:
        return iter(self._tasks)

    def __len__(self) -> int:
        return len(self._tasks)

    def __getitem__(self, env_id: str) -> dict[str, Any]:
        from agents import ADAM_KWARGS, PAPER_PPO_KWARGS, Rollout

        task = self._tasks[env_id]
        recipe = recipe_of(self.extractor)
        values = {"model": str(self._fitted(env_id))} if recipe.fitted else {}
        policy, policy_kwargs = recipe.policy(recipe.options(**values))
        return {
            "n_timesteps": task.paper_steps,
            "n_envs": 1,  # the paper's one environment x 128 steps per update
            "policy": policy,
            **PAPER_PPO_KWARGS,
            **Rollout.ppo_defaults(1),
            "policy_kwargs": {"optimizer_kwargs": dict(ADAM_KWARGS), **policy_kwargs},
        }

    def _fitted(self, env_id: str) -> Path:
        """The fitted model's file; FileNotFoundError naming the commands that fit it."""
        path = model_file(env_id, self.extractor)
        if path.is_file():
            return path
        layout = self._tasks[env_id].layout
        data = f"data/{layout.data_file('train')}"
        make = f"make {default_model_path(env_id, self.extractor)}"
        has_make = layout.name == "starmaze"
        raise FileNotFoundError(
            f"the zoo's {self.extractor} entry for {env_id} needs a fitted model at {path} "
            f"(set {MODELS_ENV} to the folder that holds {path.name}). Fit it"
            + (f" with `{make}`, or" if has_make else "")
            + f" with: python -m envs.collect --env {layout.env_id} --steps {PAPER_FRAMES} "
            f"--seed 0 --out {data} && python -m experiments.fit_{self.extractor} --data {data} "
            f"--out {path}"
        )


def hyperparameters(extractor: str) -> ZooHyperparams:
    """The zoo's entries for ``extractor`` ("hsfa", "pca", "naturecnn" or "customcnn")."""
    return ZooHyperparams(extractor)


#: read by ``-conf experiments.zoo``: hSFA, the paper's method
hyperparams = hyperparameters("hsfa")
