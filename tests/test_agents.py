"""agents: the SB3 features extractors, the fast path and the training / evaluation CLIs."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from agents import (
    CustomCNN,
    FeatureVecEnv,
    HSFAExtractor,
    ImagePCA,
    PCAExtractor,
    make_ppo,
)
from experiments import evaluate, train
from experiments.runs import training, vec_env
from experiments.runs.files import claim_run, read_scalars
from torch_sfa import HSFA, LayerConfig
from torch_sfa.io import file_sha256

ENV = "MiniWorld-StarMazeArm-v0"
SMALL_PPO = dict(n_steps=64, batch_size=64, n_epochs=2)  # few, short updates: a quick test


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """The tiny networks here run faster on one thread, above all on a shared machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def models(hsfa_file, pca_file):
    return {"hsfa": hsfa_file, "pca": pca_file}


def observations(ppo: PPO, n: int = 8) -> np.ndarray:
    """n observations as the policy sees them (channel-first after SB3's transpose)."""
    env = ppo.get_env()
    obs = [env.reset()]
    for _ in range(n - 1):
        obs.append(env.step(np.array([env.action_space.sample()]))[0])
    return np.concatenate(obs)


def features(ppo: PPO, obs: np.ndarray) -> torch.Tensor:
    with torch.no_grad():
        x = ppo.policy.obs_to_tensor(obs)[0]
        return ppo.policy.extract_features(x, ppo.policy.features_extractor)


@pytest.mark.parametrize(
    "extractor, fast, n_features",
    [
        ("hsfa", False, 32),
        ("pca", False, 32),
        ("customcnn", False, 1120),
        ("naturecnn", False, 512),
        ("hsfa", True, 32),
    ],
)
def test_each_extractor_trains_inside_ppo(extractor, fast, n_features, models):
    ppo = make_ppo(
        vec_env.make_env(ENV, seed=0),
        extractor,
        models.get(extractor),
        precompute_features=fast,
        seed=0,
        **SMALL_PPO,
    )
    before = [p.detach().clone() for p in ppo.policy.action_net.parameters()]
    ppo.learn(256)
    assert ppo.num_timesteps == 256
    assert ppo.policy.features_dim == n_features
    assert any(
        not torch.equal(a, p)
        for a, p in zip(before, ppo.policy.action_net.parameters(), strict=True)
    )
    if extractor != "naturecnn":  # SB3's default 64-64 head, as in the paper
        widths = [
            m.out_features
            for m in ppo.policy.mlp_extractor.policy_net
            if isinstance(m, torch.nn.Linear)
        ]
        assert widths == [64, 64]


def test_make_ppo_uses_the_paper_settings(hsfa_file):
    ppo = make_ppo(vec_env.make_env(ENV, seed=0), "hsfa", hsfa_file)
    assert (ppo.n_steps, ppo.batch_size, ppo.ent_coef, ppo.n_epochs) == (128, 128, 0.01, 10)
    # several environments share the 128 steps of each update
    assert make_ppo(vec_env.make_env(ENV, 4, seed=0), "hsfa", hsfa_file).n_steps == 32
    assert ppo.learning_rate == 2.5e-4 and ppo.clip_range(1.0) == 0.1
    assert isinstance(ppo.policy.features_extractor, HSFAExtractor)
    # SB3's Adam, fused into one kernel per update
    (group,) = ppo.policy.optimizer.param_groups
    assert isinstance(ppo.policy.optimizer, torch.optim.Adam)
    assert group["eps"] == 1e-5 and group["fused"]


def test_save_and_load_reproduce_features_and_actions_without_the_model_file(hsfa_file, tmp_path):
    model_copy = tmp_path / "hsfa.pt"
    shutil.copy(hsfa_file, model_copy)
    ppo = PPO(
        "CnnPolicy",
        vec_env.make_env(ENV, seed=1),
        seed=0,
        **SMALL_PPO,
        policy_kwargs=dict(
            features_extractor_class=HSFAExtractor,
            features_extractor_kwargs=dict(model=str(model_copy)),
        ),
    )
    ppo.learn(128)
    obs = observations(ppo)
    expected_features = features(ppo, obs)
    expected_actions, _ = ppo.predict(obs, deterministic=True)
    ppo.save(tmp_path / "agent.zip")
    model_copy.unlink()  # the zip alone must suffice

    loaded = PPO.load(tmp_path / "agent.zip", env=vec_env.make_env(ENV, seed=1))
    assert torch.equal(features(loaded, obs), expected_features)
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], expected_actions)


def test_frozen_hsfa_does_not_change_while_learning(hsfa_file):
    ppo = make_ppo(vec_env.make_env(ENV, seed=0), "hsfa", hsfa_file, seed=0, **SMALL_PPO)
    hsfa = ppo.policy.features_extractor.model
    before = {k: v.clone() for k, v in hsfa.state_dict().items()}
    ppo.learn(256)
    assert list(hsfa.parameters()) == []  # frozen: buffers only, nothing for the optimizer
    assert not hsfa.training
    after = hsfa.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_trainable_hsfa_is_trained_with_the_policy(hsfa_file):
    ppo = make_ppo(
        vec_env.make_env(ENV, seed=0), "hsfa", hsfa_file, trainable=True, seed=0, **SMALL_PPO
    )
    hsfa = ppo.policy.features_extractor.model
    in_optimizer = {id(p) for group in ppo.policy.optimizer.param_groups for p in group["params"]}
    assert all(id(p) in in_optimizer for p in hsfa.parameters())
    before = [p.detach().clone() for p in hsfa.parameters()]
    ppo.learn(128)
    assert any(not torch.equal(a, p) for a, p in zip(before, hsfa.parameters(), strict=True))


@pytest.mark.parametrize("kind, extractor_class", [("hsfa", HSFAExtractor), ("pca", PCAExtractor)])
def test_features_equal_the_fitted_model_whatever_normalize_images(kind, extractor_class, models):
    fitted = (HSFA if kind == "hsfa" else ImagePCA).load(models[kind])
    results = []
    for normalize in (True, False):
        ppo = PPO(
            "CnnPolicy",
            vec_env.make_env(ENV, seed=2),
            policy_kwargs=dict(
                features_extractor_class=extractor_class,
                normalize_images=normalize,
                features_extractor_kwargs=dict(model=str(models[kind])),
            ),
        )
        obs = observations(ppo, 4)
        results.append(features(ppo, obs))
    with torch.no_grad():
        # contiguous uint8 (N, C, H, W) frames: exactly what the model was fitted on
        direct = fitted(torch.as_tensor(np.ascontiguousarray(obs)))
    assert torch.equal(results[0], direct) and torch.equal(results[1], direct)
    assert (direct.abs() < 4).float().mean() > 0.5  # informative, not clipped, features


def test_feature_vec_env_gives_the_extractor_features(hsfa_file):
    raw = vec_env.make_env(ENV, seed=3)
    fast = FeatureVecEnv(vec_env.make_env(ENV, seed=3), HSFAExtractor, model=hsfa_file)
    assert fast.observation_space.shape == (32,)
    obs_raw, obs_fast = raw.reset(), fast.reset()  # (1, 60, 80, 3) uint8 and (1, 32)
    extractor = HSFAExtractor(spaces.Box(0, 255, (3, 60, 80), np.uint8), model=hsfa_file)
    for _ in range(5):
        expected = extractor(torch.as_tensor(obs_raw).permute(0, 3, 1, 2).float() / 255.0)
        assert np.array_equal(obs_fast, expected.numpy())
        action = np.array([2])
        obs_raw, obs_fast = raw.step(action)[0], fast.step(action)[0]


def test_custom_cnn_mirrors_the_hsfa_geometry():
    cnn = CustomCNN(spaces.Box(0, 255, (3, 60, 80), np.uint8))
    convs = [m for m in cnn.cnn if isinstance(m, torch.nn.Conv2d)]
    assert [(c.kernel_size, c.stride, c.out_channels) for c in convs] == [
        ((10, 10), (5, 5), 32),
        ((3, 3), (2, 2), 32),
        ((1, 1), (1, 1), 32),
    ]
    assert cnn.features_dim == 32 * 5 * 7
    assert cnn(torch.rand(2, 3, 60, 80)).shape == (2, 1120)


def test_image_pca_round_trip_and_pixel_scaling(frames, tmp_path):
    x = frames[0][:200]
    pca = ImagePCA((3, 60, 80), n_components=8).fit(x)
    pca.save(tmp_path / "pca.pt")
    loaded = ImagePCA.load(tmp_path / "pca.pt")
    chw = torch.as_tensor(x[:10]).permute(0, 3, 1, 2)
    assert torch.equal(loaded(chw), pca(chw))
    # uint8 pixels and floats in [0, 1] are the same input, flattened in (C, H, W) order
    assert torch.equal(pca(chw), pca.pca((chw.float() / 255.0).flatten(1)))


def test_train_resumes_the_step_count_and_the_logs(hsfa_file, tmp_path, capsys):
    args = [
        "--env",
        ENV,
        "--extractor",
        "hsfa",
        "--model",
        str(hsfa_file),
        "--seed",
        "0",
        "--checkpoint-every",
        "128",
        "--run-dir",
        str(tmp_path / "run"),
        "--no-progress",
    ]
    run = train.main([*args, "--steps", "256"])
    assert PPO.load(run.checkpoint).num_timesteps == 256  # written at the end too
    assert PPO.load(run.final).num_timesteps == 256
    assert run.read_settings()["rollout"] == "16 envs x 8 steps, 2 workers"
    with pytest.raises(SystemExit):  # an existing run is never silently overwritten
        train.main([*args, "--steps", "512"])

    train.main([*args, "--steps", "512", "--resume"])
    assert PPO.load(run.final).num_timesteps == 512
    logs = EventAccumulator(str(run.tensorboard)).Reload()
    assert [e.step for e in logs.Scalars("time/fps")] == [128, 256, 384, 512]
    assert "train/value_loss" in logs.Tags()["scalars"]
    # the small record kept without the agent and logs: step count and the curve as logged
    curve = run.read_curve()
    assert curve["trained_steps"] == 512 and curve["tag"] == "rollout/ep_len_mean"
    assert curve["steps"] == read_scalars(run.tensorboard)[0].tolist()
    for path in (run.final, run.checkpoint):
        path.unlink()
    assert run.trained_steps() == 512

    # a run stopped before its first checkpoint starts afresh: its old logs are dropped
    stopped = tmp_path / "stopped"
    shutil.copytree(run.tensorboard, stopped / "tb")
    args[args.index("--run-dir") + 1] = str(stopped)
    capsys.readouterr()
    again = train.main([*args, "--steps", "256", "--resume"])
    assert "nothing to resume in" in capsys.readouterr().out  # said, not silent
    logs = EventAccumulator(str(again.tensorboard)).Reload()
    assert [e.step for e in logs.Scalars("time/fps")] == [128, 256]


def test_vectorised_training_then_evaluation_beside_random(
    hsfa_file, tmp_path, capsys, monkeypatch
):
    made = []
    make_env = training.make_env
    monkeypatch.setattr(
        training, "make_env", lambda *a, **k: made.append(k["vec_env"]) or make_env(*a, **k)
    )
    run = train.main(
        [
            "--env",
            "MiniWorld-FourColoredRooms-v0",  # episodes of at most 250 steps: a quick evaluation
            "--extractor",
            "hsfa",
            "--model",
            str(hsfa_file),
            "--precompute-features",
            "--n-envs",
            "2",
            "--vec-env",
            "dummy",
            "--steps",
            "256",
            "--no-progress",
            "--run-dir",
            str(tmp_path / "run"),
        ]
    )
    assert PPO.load(run.checkpoint).n_envs == 2 and made == ["dummy"]  # --vec-env dummy
    assert PPO.load(run.checkpoint).n_steps == 64  # 2 x 64: the paper's 128 steps per update
    cache = tmp_path / "random"
    summary = evaluate.main([str(run.root), "--episodes", "1", "--random-cache", str(cache)])
    out = capsys.readouterr().out
    assert "agent (stochastic)" in out and "random" in out
    for key in ("agent", "random"):
        assert 1 <= summary[key]["min"] <= summary[key]["mean"] <= summary[key]["max"] <= 250
        assert list(summary[key]["actions"]) == ["turn left", "turn right", "move forward"]
    assert "move forward" in out and (run.root / "evaluation.json").is_file()
    assert summary["scheme"] == "seeded-episodes" and summary["n_envs"] == 1
    assert summary["random_cache"].startswith(str(cache))
    assert (summary["agent_file"], summary["agent_steps"]) == ("model.zip", 256)


def test_evaluation_neither_replaces_an_evaluation_nor_takes_a_checkpoint_for_final(
    hsfa_file, tmp_path, capsys
):
    flags = ["--n-envs", "2", "--vec-env", "dummy", "--no-progress", "--precompute-features"]
    run = train.main(["--model", str(hsfa_file), *flags, "--steps", "128",
                      "--run-dir", str(tmp_path / "run")])  # fmt: skip
    one = [str(run.root), "--episodes", "1", "--no-random", "--seed", "7"]
    evaluate.main(one)
    with pytest.raises(SystemExit):
        evaluate.main(one)
    err = capsys.readouterr().err
    assert "evaluation.json exists (1 episodes, seed 7): pass --overwrite to replace it" in err
    with claim_run(run.root):  # as a training of the run holds it
        with pytest.raises(SystemExit):
            evaluate.main([*one, "--overwrite"])
        assert "pass --checkpoint to evaluate its latest checkpoint" in capsys.readouterr().err
        summary = evaluate.main([*one, "--overwrite", "--checkpoint"])
    assert (summary["agent_file"], summary["agent_steps"]) == ("checkpoint.zip", 128)
    # --video: the first episode as the evaluation played it
    with pytest.raises(SystemExit):
        evaluate.main([*one, "--overwrite", "--video", str(tmp_path / "e.avi")])
    assert "--video" in capsys.readouterr().err and not (tmp_path / "e.avi").exists()
    evaluate.main([*one, "--overwrite", "--video", str(tmp_path / "e.gif")])
    assert "video of 1 episode(s)" in capsys.readouterr().out and (tmp_path / "e.gif").is_file()
    # on another task: printed, not recorded in the run
    before = run.evaluation.read_bytes()
    evaluate.main([*one, "--env", "MiniWorld-WallGap-v0"])
    assert "printed, not recorded in the run" in capsys.readouterr().out
    assert run.evaluation.read_bytes() == before
    # an agent of another kind copied in: refused
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.pixel_agent import _Spaces

    agent = PPO.load(run.final)
    spaces_only = _Spaces(agent.observation_space, agent.action_space)
    other = PPO("CnnPolicy", DummyVecEnv([lambda: spaces_only]), n_steps=8)
    other.num_timesteps = agent.num_timesteps  # as far on as the checkpoint: the one evaluated
    other.save(run.final)
    with pytest.raises(SystemExit):
        evaluate.main([*one, "--overwrite"])
    assert "NatureCNN features extractor, but its run.json records the hsfa" in (
        capsys.readouterr().err
    )
    # a training that has saved no checkpoint yet
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    with claim_run(fresh), pytest.raises(SystemExit):
        evaluate.main([str(fresh), "--episodes", "1"])
    assert "is still training (pid" in capsys.readouterr().err


def test_a_run_s_settings_and_results_are_tensorboard_hparams(hsfa_file, tmp_path):
    from tensorboard.plugins.hparams.plugin_data_pb2 import HParamsPluginData

    flags = ["--n-envs", "2", "--vec-env", "dummy", "--no-progress", "--precompute-features"]
    run = train.main(["--model", str(hsfa_file), *flags, "--steps", "128", "--seed", "3",
                      "--run-dir", str(tmp_path / "run")])  # fmt: skip
    evaluate.main([str(run.root), "--episodes", "1", "--no-random"])
    logs = EventAccumulator(str(run.tensorboard)).Reload()
    content = logs.PluginTagToContent("hparams")
    start = HParamsPluginData.FromString(content["_hparams_/session_start_info"])
    hparams = start.session_start_info.hparams
    assert hparams["extractor"].string_value == "hsfa" and hparams["seed"].number_value == 3
    assert hparams["ppo/ent_coef"].number_value == pytest.approx(0.003)
    assert hparams["steps"].number_value == 128
    experiment = HParamsPluginData.FromString(content["_hparams_/experiment"]).experiment
    metrics = {m.name.tag for m in experiment.metric_infos}
    assert metrics == {"rollout/ep_len_mean", "eval/mean_episode_length"}
    (evaluated,) = logs.Scalars("eval/mean_episode_length")
    saved = json.loads(run.evaluation.read_text())
    assert (evaluated.step, evaluated.value) == (128, pytest.approx(saved["agent"]["mean"]))


def test_a_run_refuses_a_feature_model_that_is_not_its_own(hsfa_file, tmp_path, capsys):
    flags = ["--n-envs", "2", "--vec-env", "dummy", "--no-progress", "--precompute-features"]
    args = ["--model", str(hsfa_file), *flags, "--run-dir", str(tmp_path / "run")]
    run = train.main([*args, "--steps", "128"])
    recorded = run.read_settings()["feature_model_sha256"]
    assert recorded == file_sha256(run.feature_model) == file_sha256(hsfa_file)
    other = HSFA.load(hsfa_file)  # the same shape, other weights
    with torch.no_grad():
        other.layers[0].reduce.weight.mul_(1.01)
    other.save(run.feature_model)
    message = "feature_model.pt is not the model this run was trained on (sha256 "
    with pytest.raises(SystemExit):
        evaluate.main([str(run.checkpoint), "--episodes", "1", "--no-random"])
    assert message in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train.main([*args, "--steps", "256", "--resume"])
    assert message in capsys.readouterr().err


def test_bad_arguments_fail_with_a_clear_message(hsfa_file, tmp_path, capsys):
    base = ["--steps", "128", "--run-dir", str(tmp_path / "run"), "--no-progress"]
    with pytest.raises(SystemExit):
        train.main(["--env", "MiniWorld-Nowhere-v0", "--model", str(hsfa_file), *base])
    err = capsys.readouterr().err
    assert "unknown env 'MiniWorld-Nowhere-v0'" in err and ENV in err

    with pytest.raises(SystemExit):
        train.main(["--env", ENV, "--extractor", "resnet", *base])
    err = capsys.readouterr().err
    assert "invalid choice: 'resnet'" in err and "hsfa" in err

    with pytest.raises(SystemExit):
        train.main(["--env", ENV, "--model", str(tmp_path / "missing.pt"), *base])
    assert "missing.pt does not exist: fit it with" in capsys.readouterr().err

    # an hSFA fitted on 20 x 20 frames cannot read 60 x 80 observations
    small = HSFA((3, 20, 20), [LayerConfig(8, field=(10, 10), stride=(10, 10)), LayerConfig(4)])
    rng = np.random.default_rng(0)
    small.fit(rng.integers(0, 256, (300, 3, 20, 20), dtype=np.uint8), progress=False)
    small.save(tmp_path / "small.pt")
    with pytest.raises(SystemExit):
        train.main(["--env", ENV, "--model", str(tmp_path / "small.pt"), *base])
    err = capsys.readouterr().err
    assert "fitted on frames of shape (C, H, W) = (3, 20, 20)" in err and "(3, 60, 80)" in err
    with pytest.raises(ValueError, match="fitted on frames of shape"):
        HSFAExtractor(spaces.Box(0, 255, (3, 60, 80), np.uint8), model=small)
