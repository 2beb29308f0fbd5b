"""--algo recurrent-ppo: sb3-contrib's RecurrentPPO trains, resumes and is evaluated with its
LSTM state carried from step to step."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from functools import partial
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.vec_env import DummyVecEnv

import agents
from agents import ALGORITHMS, FeatureVecEnv, HSFAExtractor, RecurrentStepper
from experiments import evaluate, train
from experiments.runs import episodes, training
from experiments.runs.episodes import EpisodeCounter, EpisodeSeeds, play_episodes
from experiments.runs.files import variant_label
from experiments.runs.training import TrainConfig, TrainingError

ENV = "MiniWorld-StarMazeArm-v0"
ROOT = Path(__file__).resolve().parents[1]


class Countdown(gym.Env):
    """Episodes of ``2 + seed % 3`` steps whatever the actions; observations drawn from the
    seed, so each episode's are its own."""

    observation_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = spaces.Discrete(3)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple:
        self.rng, self.left = np.random.default_rng(seed), 2 + (seed or 0) % 3
        return self._obs(), {}

    def step(self, action: int) -> tuple:
        self.left -= 1
        return self._obs(), 0.0, self.left == 0, False, {}

    def _obs(self) -> np.ndarray:
        return self.rng.uniform(-1, 1, 3).astype(np.float32)


def countdowns(seeds: list[int], n_envs: int, tmp_path: Path) -> DummyVecEnv:
    """``n_envs`` Countdown copies that play the episodes of ``seeds`` as episode_env's do."""
    counter = EpisodeCounter(tmp_path / f"next{n_envs}", start=n_envs)
    return DummyVecEnv(
        [partial(lambda j: EpisodeSeeds(Countdown(), seeds, j, counter), j) for j in range(n_envs)]
    )


@pytest.fixture
def lstm_agent(tmp_path):
    """A small untrained RecurrentPPO whose actions depend strongly on its LSTM state."""
    agent = RecurrentPPO(
        "MlpLstmPolicy",
        countdowns([0], 1, tmp_path),
        policy_kwargs=dict(lstm_hidden_size=8, net_arch=[]),
        seed=0,
        device="cpu",
    )
    with torch.no_grad():  # ortho init's gain of 0.01: nearly uniform, whatever the state
        agent.policy.action_net.weight.mul_(1000)
        for weight in agent.policy.lstm_actor.parameters():
            weight.mul_(5)
    return agent


def test_the_stepper_carries_each_environment_s_state_and_resets_it_at_an_episode_start(
    lstm_agent,
):
    stepper = ALGORITHMS["recurrent-ppo"].stepper(lstm_agent, n_envs=3)
    assert isinstance(stepper, RecurrentStepper) and stepper.state[0].shape == (1, 3, 8)
    seen = []
    original = lstm_agent.policy.get_distribution

    def spy(obs, state, starts):
        distribution, out = original(obs, state, starts)
        seen.append((state[0].clone(), starts.clone(), out[0].clone()))
        return distribution, out

    lstm_agent.policy.get_distribution = spy
    obs = np.random.default_rng(0).uniform(-1, 1, (4, 3, 3)).astype(np.float32)
    stepper.probabilities(obs[0], np.arange(3), np.ones(3, bool))
    probs = stepper.probabilities(obs[1, [0, 2]], np.array([0, 2]), np.array([False, True]))
    (_, _, first), (given, starts, _) = seen
    assert torch.equal(given, first[:, [0, 2]])  # step t+1 starts from step t's state
    assert starts.tolist() == [0.0, 1.0]
    assert torch.equal(stepper.state[0][:, 1], first[:, 1])  # a parked environment's is kept
    # the state at an episode start is dropped: as a fresh stepper's first step
    fresh = ALGORITHMS["recurrent-ppo"].stepper(lstm_agent, n_envs=1)
    again = fresh.probabilities(obs[1, [2]], np.array([0]), np.array([True]))
    np.testing.assert_allclose(probs[1], again[0], atol=1e-6)
    # and the carried state matters: without it, the same observation gives other actions
    zero = fresh.probabilities(obs[1, [0]], np.array([0]), np.array([True]))
    assert np.abs(probs[0] - zero[0]).max() > 0.005


def test_the_stepper_s_predict_carries_the_state_as_its_probabilities_do(lstm_agent):
    acting, reading = (ALGORITHMS["recurrent-ppo"].stepper(lstm_agent, 2) for _ in range(2))
    obs = np.random.default_rng(1).uniform(-1, 1, (6, 2, 3)).astype(np.float32)
    for t in range(6):
        starts = np.array([t == 0, t in (0, 3)])  # environment 1 begins an episode at step 3
        actions = acting.predict(obs[t], starts, deterministic=True)
        probs = reading.probabilities(obs[t], np.arange(2), starts)
        assert actions.tolist() == probs.argmax(1).tolist()
        torch.testing.assert_close(acting.state, reading.state)


def test_an_lstm_agent_s_episodes_do_not_depend_on_how_many_environments_play_them(
    lstm_agent, tmp_path, monkeypatch
):
    seeds = list(range(9))
    starts = []
    record = RecurrentStepper.probabilities

    def spy(self, observations, envs, episode_starts):
        starts.append(int(np.sum(episode_starts)))
        return record(self, observations, envs, episode_starts)

    monkeypatch.setattr(RecurrentStepper, "probabilities", spy)
    played = [play_episodes(lstm_agent, countdowns(seeds, n, tmp_path), seeds) for n in (1, 3)]
    assert sum(starts) == 2 * len(seeds)  # each episode's first step, once
    one, three = played
    assert one.lengths.tolist() == three.lengths.tolist() == [2 + s % 3 for s in seeds]
    # the actions too: each episode starts afresh, wherever and after whichever it is played
    assert one.counts.tolist() == three.counts.tolist()


def _short_episodes(monkeypatch, steps: int = 12) -> None:
    """Evaluation episodes that end after ``steps`` steps (an untrained agent's take 1500)."""

    def short(env_id, seeds, first, counter, wrap_task):
        return EpisodeSeeds(gym.make(env_id, max_episode_steps=steps), seeds, first, counter)

    monkeypatch.setattr(episodes, "_seeded_task", short)


def test_recurrent_ppo_trains_resumes_and_is_evaluated_through_the_commands(
    hsfa_file, tmp_path, monkeypatch, capsys
):
    run_dir = tmp_path / "run"
    base = ["--env", ENV, "--extractor", "hsfa", "--model", str(hsfa_file),
            "--precompute-features", "--n-envs", "2", "--vec-env", "dummy", "--threads", "1",
            "--checkpoint-every", "128", "--run-dir", str(run_dir), "--no-progress"]  # fmt: skip
    run = train.main([*base, "--algo", "recurrent-ppo", "--steps", "256"])
    assert run.read_settings()["algorithm"] == "recurrent-ppo"
    with pytest.raises(SystemExit):  # the run's own algorithm, named, or nothing
        train.main([*base, "--steps", "512", "--resume"])
    assert "is a run of --algo recurrent-ppo, not ppo" in capsys.readouterr().err
    run = train.main([*base, "--algo", "recurrent-ppo", "--steps", "512", "--resume"])
    trained = RecurrentPPO.load(run.checkpoint, device="cpu")
    assert trained.num_timesteps == 512 and trained.n_steps == 64
    assert type(trained.policy).__name__ == "RecurrentActorCriticPolicy"  # MlpLstmPolicy
    pixels = RecurrentPPO.load(run.final, device="cpu")
    assert isinstance(pixels.policy.features_extractor, HSFAExtractor)
    assert pixels.num_timesteps == 512 and pixels.policy.lstm_actor.hidden_size == 256
    _acts_as_the_feature_agent(pixels, trained, hsfa_file)

    _short_episodes(monkeypatch)
    args = [str(run_dir), "--episodes", "3", "--workers", "0", "--no-random", "--no-progress"]
    summary = evaluate.main([*args, "--n-envs", "2"])
    assert summary["agent_steps"] == 512 and summary["algorithm"] == "recurrent-ppo"
    assert summary["agent"]["lengths"] == [12, 12, 12]
    checkpoint = evaluate.main([str(run.checkpoint), *args[1:], "--n-envs", "1", "--overwrite"])
    assert checkpoint["algorithm"] == "recurrent-ppo"  # the checkpoint, given the run's features

    assert variant_label(run.read_settings()) == "RecurrentPPO"  # its own row in the report
    assert variant_label({"extractor": "hsfa"}) == ""  # runs from before: PPO's
    _refuses_a_zip_of_another_algorithm(run, capsys)


def _acts_as_the_feature_agent(pixels, trained, hsfa_file) -> None:
    """The pixel agent's CnnLstmPolicy gives the feature agent's probabilities, step by step
    with the state carried."""
    env = gym.make(ENV)
    obs, _ = env.reset(seed=3)
    frames = [obs] + [env.step(t % 3)[0] for t in range(5)]
    env.close()
    extractor = FeatureVecEnv(DummyVecEnv([lambda: gym.make(ENV)]), HSFAExtractor, model=hsfa_file)
    on_pixels, on_features = (ALGORITHMS["recurrent-ppo"].stepper(a, 1) for a in (pixels, trained))
    for t, frame in enumerate(frames):
        start, only = np.array([t == 0]), np.array([0])
        p = on_pixels.probabilities(frame[None], only, start)
        q = on_features.probabilities(extractor.features(frame[None]), only, start)
        np.testing.assert_allclose(p, q, atol=1e-5)
    extractor.close()


def _refuses_a_zip_of_another_algorithm(run, capsys) -> None:
    """A run.json that records PPO for a RecurrentPPO agent is named, not played."""
    settings = run.read_settings()
    run.write_settings({**settings, "algorithm": "ppo"})
    with pytest.raises(SystemExit):
        evaluate.main([str(run.root), "--episodes", "1", "--no-random", "--overwrite"])
    err = capsys.readouterr().err
    assert "holds a RecurrentPPO agent, but its run.json records --algo ppo" in err
    run.write_settings(settings)


def test_a_kind_with_its_own_algorithm_or_an_advantage_floor_refuses_recurrent_ppo(
    tmp_path, capsys
):
    run_dir = tmp_path / "run"
    argv = ["--extractor", "naturecnn-slow", "--algo", "recurrent-ppo", "--run-dir", str(run_dir)]
    with pytest.raises(SystemExit):
        train.main(argv)
    (line,) = capsys.readouterr().err.strip().splitlines()[-1:]
    assert line.endswith(
        "the naturecnn-slow extractor trains with its own SlownessPPO, which --algo "
        "recurrent-ppo cannot replace: train it with --algo ppo, or choose another extractor"
    )
    config = TrainConfig(extractor="naturecnn", algo="recurrent-ppo", steps=256,
                         advantage_floor=0.1, run_dir=run_dir)  # fmt: skip
    with pytest.raises(TrainingError, match="RecurrentPPO has its own .recurrent. one"):
        training.train(config)
    with pytest.raises(TrainingError, match="unknown algorithm 'lstm'; choose one of ppo, rec"):
        training.train(TrainConfig(extractor="naturecnn", algo="lstm", run_dir=run_dir))
    assert not run_dir.exists()


def test_a_missing_sb3_contrib_names_the_install_command(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "sb3_contrib.ppo_recurrent.ppo_recurrent", None)
    with pytest.raises(agents.AlgorithmUnavailable, match=re.escape("pip install 'torch-sfa[rl]'")):
        ALGORITHMS["recurrent-ppo"].cls  # noqa: B018
    config = TrainConfig(extractor="naturecnn", algo="recurrent-ppo", run_dir=tmp_path / "r")
    with pytest.raises(TrainingError, match="needs the sb3_contrib package"):
        training.train(config)
    assert ALGORITHMS["ppo"].cls.__name__ == "PPO"


def test_sb3_contrib_is_imported_only_for_recurrent_ppo():
    code = (
        "import sys; import agents, experiments.runs.training, experiments.evaluate; "
        "assert 'sb3_contrib' not in sys.modules, 'imported'"
    )
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True)


def test_no_module_outside_the_algorithms_compares_algorithm_names():
    pattern = r'== "recurrent-ppo"\|== "ppo"\|!= "ppo"\|!= "recurrent-ppo"\|algo == '
    found = subprocess.run(["grep", "-rn", pattern, "agents/", "experiments/"], cwd=ROOT,
                           capture_output=True, text=True).stdout.splitlines()  # fmt: skip
    assert [line for line in found if not line.startswith("agents/algorithms.py")] == []


def test_an_old_run_without_an_algorithm_resumes_only_as_ppo(tmp_path, capsys):
    run_dir = tmp_path / "old"
    run_dir.mkdir()
    settings = {"env": ENV, "extractor": "naturecnn", "seed": 0, "n_envs": 16}
    (run_dir / "run.json").write_text(json.dumps(settings))
    shutil.copy(ROOT / "pyproject.toml", run_dir / "checkpoint.zip")  # a checkpoint is there
    with pytest.raises(SystemExit):
        train.main(["--extractor", "naturecnn", "--algo", "recurrent-ppo", "--run-dir",
                    str(run_dir), "--resume", "--steps", "256"])  # fmt: skip
    assert "is a run of --algo ppo, not recurrent-ppo" in capsys.readouterr().err
