"""Extractor kinds as recipes: a new kind is one Recipe, registered, and nothing else."""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

import agents
from agents import Options, Recipe, make_ppo
from experiments import evaluate, registry, train
from experiments.runs.files import variant_label

ROOT = Path(__file__).resolve().parents[1]


class ChannelMeans(BaseFeaturesExtractor):
    """A toy extractor: each channel's mean over a grid of cells, then one linear layer."""

    def __init__(self, observation_space: spaces.Box, cells: int = 2) -> None:
        super().__init__(observation_space, features_dim=8)
        self.pool = torch.nn.AdaptiveAvgPool2d(cells)
        self.linear = torch.nn.Linear(observation_space.shape[0] * cells * cells, 8)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.linear(self.pool(x).flatten(1)))


@dataclasses.dataclass(frozen=True)
class ToyOptions(Options):
    cells: int = 2

    def describe(self) -> list[str]:
        return [f"{self.cells} cells"] if self.cells != 2 else []


class CountRollouts(BaseCallback):
    rollouts = 0

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        CountRollouts.rollouts += 1


class ToyRecipe(Recipe):
    name = "toy"
    options_class = ToyOptions

    def check(self, options: Options) -> None:
        if options.cells < 1:
            raise ValueError(f"cells must be at least 1, got {options.cells}")

    def policy(self, options: Options) -> tuple[str, dict]:
        kwargs = dict(cells=options.cells)
        return "CnnPolicy", dict(features_extractor_class=ChannelMeans,
                                 features_extractor_kwargs=kwargs)  # fmt: skip

    def callbacks(self, env):
        return [CountRollouts()]


@pytest.fixture
def toy(monkeypatch):
    """The toy kind in the registry and the recipes, for this test only."""
    monkeypatch.setitem(agents.RECIPES, "toy", ToyRecipe())
    toy = registry.Extractor("toy", "Toy", fitted=False, paper=False)
    monkeypatch.setitem(registry.EXTRACTORS, "toy", toy)
    return toy


def test_a_new_kind_trains_resumes_and_evaluates_through_the_commands(toy, tmp_path):
    run_dir = tmp_path / "toy_run"
    # FourColoredRooms: an untrained agent's evaluation episodes end at 250 steps, not 1500
    base = ["--extractor", "toy", "--env", "MiniWorld-FourColoredRooms-v0", "--n-envs", "2",
            "--vec-env", "dummy", "--run-dir", str(run_dir), "--checkpoint-every", "128",
            "--no-progress"]  # fmt: skip
    CountRollouts.rollouts = 0
    run = train.main([*base, "--steps", "256"])
    assert CountRollouts.rollouts == 2  # its own callback: 256 steps, 128 per rollout
    settings = run.read_settings()
    assert settings["extractor"] == "toy" and "precompute_features" not in settings

    run = train.main([*base, "--steps", "512", "--resume"])
    agent = agents.RECIPES["toy"].algorithm.load(run.final)
    assert agent.num_timesteps == 512
    assert isinstance(agent.policy.features_extractor, ChannelMeans)

    summary = evaluate.main([str(run_dir), "--episodes", "2", "--n-envs", "2", "--workers", "0",
                             "--no-random", "--no-progress"])  # fmt: skip
    assert summary["agent_steps"] == 512 and len(summary["agent"]["lengths"]) == 2
    assert json.loads(run.evaluation.read_text())["episodes"] == 2


def test_a_kind_refuses_other_kinds_options_and_its_own_bad_ones(toy, tmp_path, capsys):
    with pytest.raises(SystemExit):
        train.main(["--extractor", "toy", "--refit-at", "1000", "--run-dir", str(tmp_path)])
    assert "--refit-at is for --extractor hsfa-online" in capsys.readouterr().err
    recipe = agents.RECIPES["toy"]
    with pytest.raises(ValueError, match="cells must be at least 1"):
        recipe.options(cells=0)
    with pytest.raises(ValueError, match="the toy extractor takes no window .its options: cells"):
        recipe.options(window=10)
    # another kind's option at its default changes nothing; a value is refused
    with pytest.raises(ValueError, match="takes no slowness_head"):
        make_ppo(None, "toy", slowness_head=4)  # refused before the environment is touched
    assert variant_label({"extractor": "toy", "cells": 3}) == "3 cells"


def test_options_round_trip_through_run_json_and_old_records_take_the_defaults():
    for name, recipe in agents.RECIPES.items():
        options = recipe.options_class()
        record = json.loads(json.dumps(options.record()))
        assert recipe.options_class.from_record(record) == options, name
    online = agents.RECIPES["hsfa-online"].options_class
    assert online.from_record({}).refit_at == agents.DEFAULT_REFITS
    assert online.from_record({"online": {"refit_at": [100, 200]}}).refit_at == (100, 200)
    # NatureCNN + slowness runs from before the head took the loss on the 512 features
    slow = agents.RECIPES["naturecnn-slow"].options_class.from_record({})
    assert slow.slowness_head == 0
    fitted = agents.FittedOptions(model="a.pt", feature_scale=0.25)
    assert fitted.differences(dataclasses.replace(fitted, model="b.pt")) == []
    assert fitted.differences(dataclasses.replace(fitted, feature_scale=1.0)) == [
        ("feature_scale", 0.25, 1.0)
    ]


def test_every_option_of_every_built_in_kind_has_a_train_flag():
    from experiments import train

    dests = {action.dest for action in train.build_parser()._actions}
    for name, recipe in agents.RECIPES.items():
        options = {field.name for field in dataclasses.fields(recipe.options_class)}
        assert options <= dests, (name, options - dests)


def test_no_module_outside_the_registry_compares_extractor_names():
    pattern = r'"hsfa-online"\|"naturecnn-slow"\|== "hsfa"\|== "pca"'
    found = subprocess.run(["grep", "-rn", pattern, "experiments/"], cwd=ROOT,
                           capture_output=True, text=True).stdout.splitlines()  # fmt: skip
    assert [line for line in found if not line.startswith("experiments/registry.py")] == []


def test_fitted_recipes_fit_and_apply_their_model():
    frames = np.random.default_rng(0).integers(0, 256, (64, 12, 16, 3), dtype=np.uint8)
    starts = np.zeros(64, bool)
    starts[0] = True
    pca = agents.RECIPES["pca"].fit_model(frames, starts)
    assert isinstance(pca, agents.ImagePCA)
    assert agents.RECIPES["pca"].extractor_class.model_class is agents.ImagePCA
    assert issubclass(agents.RECIPES["hsfa"].options_class, agents.FittedOptions)
    with pytest.raises(ValueError, match="the pca extractor takes no trainable"):
        agents.RECIPES["pca"].options(model="pca.pt", trainable=True)
    with pytest.raises(ValueError, match="needs a fitted model"):
        agents.RECIPES["hsfa"].options()
    assert agents.RECIPES["hsfa-online"].options(refit_at=4096).refit_at == (4096,)  # one fit
    with pytest.raises(ValueError, match="precompute_features must be True or False, got 'yes'"):
        agents.RECIPES["pca"].options(model="pca.pt", precompute_features="yes")
    with pytest.raises(ValueError, match="refit_at is a sequence of step counts"):
        agents.RECIPES["hsfa-online"].options(refit_at="soon")


@pytest.mark.parametrize(
    ("change", "says"),
    [
        (dict(run_dir=None, seed=-1), "seed must be in 0 .. 2**32 - 1"),
        (dict(steps="256"), "steps must be a whole number"),
        (dict(ent_coef=float("nan")), "ent_coef must be a finite number >= 0"),
        (dict(ent_coef=-0.5), "ent_coef must be a finite number >= 0"),
        (dict(advantage_floor=0.0), "advantage_floor must be positive"),
        (dict(device="tpu9"), "is not a torch device"),
        (dict(options=["a.pt"]), "options must be the kind's Options or a mapping"),
        (dict(rollout=(2, 0)), "rollout must be an agents.Rollout, e.g. Rollout(16, 2)"),
        (dict(resume="no"), "resume must be True or False, got 'no'"),
        (dict(checkpoint_every=None), "checkpoint_every must be a whole number, got None"),
        (dict(seed=np.int64(-2)), "seed must be in 0 .. 2**32 - 1, got -2"),  # numpy: a count
        *(
            [(dict(device="cuda"), "this machine has no CUDA device")]
            if not torch.cuda.is_available()
            else []
        ),
    ],
)
def test_a_training_config_out_of_range_is_refused_before_anything_is_written(
    tmp_path, change, says
):
    from experiments.runs.training import TrainConfig, TrainingError, train

    config = TrainConfig(extractor="naturecnn", steps=256, run_dir=str(tmp_path / "r"))
    with pytest.raises(TrainingError, match=re.escape(says)):
        train(dataclasses.replace(config, **change))
    assert not (tmp_path / "r").exists()


def test_training_where_there_is_no_reward_warns_and_a_damaged_run_json_is_named(tmp_path):
    from agents import Rollout
    from experiments.runs.training import TrainConfig, TrainingError, train

    config = TrainConfig(env="MiniWorld-StarMaze-v0", extractor="naturecnn", steps=64,
                         rollout=Rollout(2, 0), vec_env="dummy", device="cpu", progress=False,
                         run_dir=tmp_path / "r")  # fmt: skip
    with pytest.warns(
        UserWarning, match="has no target, so no reward: .* MiniWorld-StarMazeArm-v0"
    ):
        run = train(config)
    settings = json.loads(run.settings.read_text())
    del settings["n_envs"]
    run.settings.write_text(json.dumps(settings))
    with pytest.warns(UserWarning), pytest.raises(TrainingError, match="does not record n_envs"):
        train(dataclasses.replace(config, steps=128, resume=True))
