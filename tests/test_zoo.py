"""The RL Baselines3 Zoo's way in: experiments.zoo's hyperparameters, rl_zoo3.train and enjoy.

Also that SB3's orthogonal initialisation leaves a fitted hSFA as it was saved, whether PPO is
built by ``make_ppo`` or from the zoo's entry.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

pytest.importorskip("rl_zoo3", reason="the RL Zoo is not installed: pip install '.[zoo]'")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402
from stable_baselines3.common.vec_env import VecEnv, VecTransposeImage  # noqa: E402

import envs  # noqa: E402, F401  (registers the ids)
from agents import ADAM_KWARGS, CustomCNN, HSFAExtractor, PCAExtractor, make_ppo  # noqa: E402
from experiments.registry import TASKS  # noqa: E402
from experiments.zoo import MODELS_ENV, hyperparameters  # noqa: E402
from torch_sfa import HSFA  # noqa: E402

ENV = "MiniWorld-StarMazeArm-v0"
#: the zoo's keys that are not PPO's arguments
ZOO_ONLY = ("n_timesteps", "n_envs")


@pytest.fixture(scope="module")
def models(hsfa_file, tmp_path_factory) -> Path:
    """A models folder as the zoo's entries read it: the tests' small hSFA as StarMaze's."""
    folder = tmp_path_factory.mktemp("zoo_models")
    shutil.copy(hsfa_file, folder / "starmaze_hsfa.pt")
    return folder


@pytest.fixture
def env() -> VecEnv:
    venv = make_vec_env(ENV, n_envs=1, seed=0)
    yield venv
    venv.close()


def tensors(module: nn.Module) -> dict[str, torch.Tensor]:
    """Every parameter and buffer of ``module`` (non-persistent ones included), by name."""
    return {**dict(module.named_parameters()), **dict(module.named_buffers())}


def assert_fitted_state(agent: PPO, path: Path) -> None:
    """The agent's hSFA holds exactly the tensors of the model saved at ``path``."""
    extractor = agent.policy.features_extractor
    assert isinstance(extractor, HSFAExtractor)
    got, saved = tensors(extractor.model), tensors(HSFA.load(path))
    assert got.keys() == saved.keys()
    changed = [name for name in saved if not torch.equal(got[name].cpu(), saved[name])]
    assert changed == [], f"tensors of the fitted hSFA changed: {changed}"


def zoo_ppo(env: VecEnv, extractor: str = "hsfa") -> PPO:
    """PPO as rl_zoo3.train builds it from the entry (the zoo transposes image observations)."""
    entry = hyperparameters(extractor)[ENV]
    kwargs = {k: v for k, v in entry.items() if k not in ZOO_ONLY}
    return PPO(env=VecTransposeImage(env), seed=0, device="cpu", **kwargs)


def test_every_paper_task_has_an_entry_of_each_kind(models, monkeypatch):
    monkeypatch.setenv(MODELS_ENV, str(models))
    classes = {"naturecnn": None, "customcnn": CustomCNN}
    for extractor, cls in classes.items():
        entries = hyperparameters(extractor)
        assert set(entries) == {task.env_id for task in TASKS.values()}
        for task in TASKS.values():
            entry = entries[task.env_id]
            assert entry["n_timesteps"] == task.paper_steps and entry["n_envs"] == 1
            assert entry["policy"] == "CnnPolicy"
            assert entry["policy_kwargs"].get("features_extractor_class") is cls
            assert not {"frame_stack", "normalize", "env_wrapper"} & set(entry)
    hsfa = hyperparameters("hsfa")[ENV]["policy_kwargs"]
    assert hsfa["features_extractor_class"] is HSFAExtractor
    assert hsfa["features_extractor_kwargs"] == {"model": str(models / "starmaze_hsfa.pt")}
    assert hsfa["optimizer_kwargs"] == ADAM_KWARGS


def test_a_missing_model_names_the_commands_that_fit_it(tmp_path, monkeypatch):
    monkeypatch.setenv(MODELS_ENV, str(tmp_path))
    with pytest.raises(FileNotFoundError, match="make models/starmaze_hsfa.pt"):
        hyperparameters("hsfa")[ENV]
    with pytest.raises(FileNotFoundError, match="envs.collect --env MiniWorld-WallGapEmpty-v0"):
        hyperparameters("pca")["MiniWorld-WallGap-v0"]
    monkeypatch.delenv(MODELS_ENV)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "models" / "starmaze_pca.pt")):
        hyperparameters("pca")[ENV]
    pca = hyperparameters("pca")
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "starmaze_pca.pt").touch()  # found (read when the policy is built)
    assert pca[ENV]["policy_kwargs"]["features_extractor_class"] is PCAExtractor


def test_the_zoo_entry_is_make_ppos_one_environment_agent(env, models, monkeypatch):
    monkeypatch.setenv(MODELS_ENV, str(models))
    ours, zoos = make_ppo(env, "hsfa", models / "starmaze_hsfa.pt", device="cpu"), zoo_ppo(env)
    for name in ("n_steps", "batch_size", "n_epochs", "ent_coef", "normalize_advantage", "gamma"):
        assert getattr(zoos, name) == getattr(ours, name), name
    assert zoos.learning_rate == ours.learning_rate == 2.5e-4
    assert zoos.clip_range(1.0) == ours.clip_range(1.0) == 0.1
    assert zoos.policy.optimizer.defaults["eps"] == ours.policy.optimizer.defaults["eps"] == 1e-5
    assert type(zoos.policy) is type(ours.policy)


@pytest.mark.parametrize("build", ["make_ppo", "make_ppo trainable", "zoo"])
def test_orthogonal_init_leaves_the_fitted_hsfa_as_saved(build, env, models, monkeypatch):
    monkeypatch.setenv(MODELS_ENV, str(models))
    path = models / "starmaze_hsfa.pt"
    if build == "zoo":
        agent = zoo_ppo(env)
    else:
        agent = make_ppo(env, "hsfa", path, trainable=build.endswith("trainable"), device="cpu")
    assert agent.policy.ortho_init  # SB3 re-initialised the features extractor's modules
    assert_fitted_state(agent, path)


def zoo(script: str, *args: str, cwd: Path, models: Path) -> str:
    """``python -m rl_zoo3.<script>`` on StarMazeArm with our ids; its output."""
    command = [sys.executable, "-m", f"rl_zoo3.{script}", "--algo", "ppo", "--env", ENV]
    command += ["--gym-packages", "envs", "--seed", "0", "--num-threads", "1", "--device", "cpu"]
    environ = {**os.environ, MODELS_ENV: str(models), "MPLBACKEND": "Agg"}
    done = subprocess.run(
        [*command, *args], cwd=cwd, env=environ, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done.stdout


@pytest.mark.slow
def test_rl_zoo_trains_and_enjoys_an_hsfa_agent(models, tmp_path):
    logs = tmp_path / "logs"
    zoo("train", "-conf", "experiments.zoo", "-f", str(logs), "-n", "256", cwd=tmp_path,
        models=models)  # fmt: skip
    run = logs / "ppo" / f"{ENV}_1"
    agent = PPO.load(run / f"{ENV}.zip", device="cpu")
    assert agent.num_timesteps == 256
    assert agent.n_steps == 128 and agent.ent_coef == 0.01
    assert_fitted_state(agent, models / "starmaze_hsfa.pt")  # frozen: neither init nor PPO
    out = zoo("enjoy", "-f", str(logs), "--no-render", "-n", "200", cwd=tmp_path, models=models)
    assert f"Loading {run / ENV}.zip" in out
