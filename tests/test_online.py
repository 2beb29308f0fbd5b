"""Online slow features: the frame window, aligned refits, and the agents built on them."""

from __future__ import annotations

import inspect
import json
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import stable_baselines3
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.logger import configure
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.vec_env import DummyVecEnv
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from agents import OnlineHSFAVecEnv, SlownessCnnPolicy, SlownessPPO, saved_online_hsfa
from agents.slowness_ppo import IndexedRolloutBuffer, time_order
from envs.dataset import write_dataset
from envs.walk import collect
from experiments import analyze, evaluate, train
from torch_sfa import HSFA, LayerConfig, VideoWindow, orthogonal_alignment, slowness_loss

LAYERS = [LayerConfig(6, field=(4, 4), stride=(4, 4)), LayerConfig(8)]


def _videos(n_streams: int, steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(n_streams, steps, 12, 16, 3) uint8 drifting blobs and (n_streams, steps) starts."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[:12, :16]
    pos = np.cumsum(rng.normal(0, 0.7, (n_streams, steps, 2)), axis=1) % [12, 16]
    blob = np.exp(-((y - pos[..., :1, None]) ** 2 + (x - pos[..., 1:, None]) ** 2) / 8)
    noise = rng.integers(0, 30, (n_streams, steps, 12, 16, 3))
    frames = (blob[..., None] * 200 + noise).astype(np.uint8)
    starts = rng.random((n_streams, steps)) < 0.02
    return frames, starts


def test_window_fit_equals_an_offline_fit_of_each_streams_video():
    frames, starts = _videos(3, 400)
    window = VideoWindow(capacity=3 * 300, n_streams=3, batch_size=64)
    for t in range(400):  # one frame of every stream per step, as a VecEnv delivers them
        window.add(frames[:, t], starts[:, t])
    assert len(window) == 900
    online = HSFA((3, 12, 16), LAYERS).fit(window, progress=False)
    # offline: the last 300 frames of each stream, one after another, each a new episode
    kept, kept_starts = frames[:, -300:], starts[:, -300:].copy()
    kept_starts[:, 0] = True
    offline = HSFA((3, 12, 16), LAYERS).fit(
        kept.reshape(-1, 12, 16, 3), kept_starts.reshape(-1), progress=False
    )
    x = torch.as_tensor(frames[0, :50]).permute(0, 3, 1, 2)
    torch.testing.assert_close(online(x), offline(x), rtol=1e-4, atol=1e-4)
    # joining the streams without the starts would pair frames of different streams
    joined = HSFA((3, 12, 16), LAYERS).fit(
        kept.reshape(-1, 12, 16, 3), starts[:, -300:].reshape(-1), progress=False
    )
    assert not torch.allclose(online(x), joined(x), atol=1e-4)

    restored = VideoWindow.from_state(window.state(), batch_size=64)
    for (a, sa), (b, sb) in zip(window, restored, strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(sa, sb)
    restored.add(frames[:, 0], starts[:, 0])  # and it goes on as the original would
    window.add(frames[:, 0], starts[:, 0])
    np.testing.assert_array_equal(window.latest(6), restored.latest(6))
    state = window.state()
    assert np.shares_memory(state["frames"], window.frames)  # a checkpoint copies nothing
    # a state listing its frames oldest first (no "slots") restores the same window
    order = window._order()
    oldest_first = {**state, "frames": window.frames[:, order], "starts": window.starts[:, order]}
    del oldest_first["slots"]
    for (a, sa), (b, sb) in zip(window, VideoWindow.from_state(oldest_first, 64), strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(sa, sb)
    partial = VideoWindow(capacity=3 * 300, n_streams=3)
    for t in range(7):
        partial.add(frames[:, t], starts[:, t])
    again = VideoWindow.from_state(partial.state())
    np.testing.assert_array_equal(
        np.concatenate([f for f, _ in again]), frames[:, :7].reshape(21, 12, 16, 3)
    )
    with pytest.raises(ValueError, match="does not match its counters"):
        VideoWindow.from_state({**partial.state(), "slots": np.arange(1, 8)})


def test_window_rejects_frames_that_do_not_fit():
    window = VideoWindow(capacity=10, n_streams=2)
    with pytest.raises(ValueError, match=r"expected \(2, \.\.\.\) frames, one per stream"):
        window.add(np.zeros((3, 4, 4, 3), np.uint8), [False] * 3)
    window.add(np.zeros((2, 4, 4, 3), np.uint8), [True, False])
    with pytest.raises(ValueError, match="frames of shape"):
        window.add(np.zeros((2, 5, 4, 3), np.uint8), [False, False])
    with pytest.raises(ValueError, match="less than one frame per stream"):
        VideoWindow(capacity=1, n_streams=2)


def test_alignment_undoes_a_rotation_and_rotating_the_hsfa_applies_one():
    frames, starts = _videos(1, 600, seed=1)
    hsfa = HSFA((3, 12, 16), LAYERS).fit(frames[0], starts[0], progress=False)
    x = torch.as_tensor(frames[0, :200]).permute(0, 3, 1, 2)
    before = hsfa(x)
    q, _ = torch.linalg.qr(torch.randn(8, 8, generator=torch.Generator().manual_seed(0)))
    delta = hsfa.delta_values.clone()
    hsfa.rotate_outputs_(q)
    after = hsfa(x)
    inside = (before.abs() < 3.5).all(1)  # the top layer clips after the rotation
    torch.testing.assert_close(after[inside], (before @ q)[inside], rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(hsfa.delta_values.sum(), delta.sum(), rtol=1e-5, atol=1e-6)
    rotation = orthogonal_alignment(after, before)
    torch.testing.assert_close(rotation, q.T, rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(rotation @ rotation.T, torch.eye(8), rtol=1e-5, atol=1e-5)


class _Blobs(gym.Env):
    """A tiny image task: random frames, episodes of 5 steps (so rollouts hold starts)."""

    observation_space = spaces.Box(0, 255, (40, 40, 3), np.uint8)
    action_space = spaces.Discrete(3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.integers(0, 255, (40, 40, 3), dtype=np.uint8), {}

    def step(self, action):
        self.t += 1
        frame = self.np_random.integers(0, 255, (40, 40, 3), dtype=np.uint8)
        return frame, float(action == 1), self.t >= 5, False, {}


def test_time_order_breaks_at_episode_starts_and_between_environments():
    starts = np.zeros((4, 2), dtype=bool)  # 4 steps x 2 envs
    starts[2, 0] = True
    indices = np.array([5, 0, 7, 2, 1, 6, 3])  # env-major positions, 4 (env 1, step 0) missing
    order, breaks = time_order(indices, 4, starts)
    np.testing.assert_array_equal(indices[order], [0, 1, 2, 3, 5, 6, 7])
    # 2 starts an episode, 5 follows a missing sample, nothing joins env 0 to env 1
    np.testing.assert_array_equal(breaks, [True, False, True, False, True, False, False])


#: what agents.slowness_ppo relies on in SB3's internals: (where, what it must hold)
_SB3_SOURCES = [
    (PPO.train, "self.rollout_buffer.get(self.batch_size)"),
    (PPO.train, "self.policy.evaluate_actions(rollout_data.observations"),
    (RolloutBuffer.get, "self._get_samples(indices["),
    (ActorCriticPolicy.__init__, "self._build(lr_schedule)"),
    (ActorCriticPolicy._build, "self.optimizer = self.optimizer_class(self.parameters()"),
    (ActorCriticPolicy.evaluate_actions, "self.extract_features(obs)"),
]
_SB3_PARAMETERS = [
    (RolloutBuffer._get_samples, ["self", "batch_inds", "env"]),
    (ActorCriticPolicy._build, ["self", "lr_schedule"]),
    (BasePolicy._get_constructor_parameters, ["self"]),
    (ActorCriticPolicy.extract_features, ["self", "obs", "features_extractor"]),
]


def _sb3_internals_changed() -> list[str]:
    """The SB3 internals of _SB3_SOURCES and _SB3_PARAMETERS that are no longer as listed."""
    changed = [
        f"{f.__qualname__} no longer contains {text!r}"
        for f, text in _SB3_SOURCES
        if text not in inspect.getsource(f)
    ]
    for f, expected in _SB3_PARAMETERS:
        found = list(inspect.signature(f).parameters)
        if found != expected:
            changed.append(f"{f.__qualname__} takes {found}, not {expected}")
    return changed


def _minibatch_positions_mismatched(buffer: IndexedRolloutBuffer) -> list[str]:
    """Minibatches of ``buffer`` (observations (step, env)) whose ``last_indices`` are not
    their positions ``env * buffer_size + step``."""
    mismatched = []
    for batch in buffer.get(3):
        env, step = np.divmod(buffer.last_indices, buffer.buffer_size)
        expected = np.stack([step, env], axis=1).astype(np.float32)
        if not np.array_equal(batch.observations.numpy(), expected):
            mismatched.append(f"indices {buffer.last_indices} gave {batch.observations.tolist()}")
    return mismatched


def test_the_sb3_internals_slowness_ppo_relies_on_are_unchanged():
    changed = _sb3_internals_changed()
    buffer = IndexedRolloutBuffer(4, spaces.Box(0, 9, (2,)), spaces.Discrete(2), n_envs=2)
    for step in range(4):
        obs = np.array([[step, env] for env in range(2)], dtype=np.float32)
        buffer.add(obs, np.zeros((2, 1)), np.zeros(2), np.zeros(2, bool), torch.zeros(2),
                   torch.zeros(2))  # fmt: skip
    buffer.compute_returns_and_advantage(torch.zeros(2), np.zeros(2, bool))
    changed += _minibatch_positions_mismatched(buffer)
    if buffer.episode_starts.shape != (4, 2):  # time_order indexes it [step, env]
        changed.append(f"get() reshaped episode_starts to {buffer.episode_starts.shape}")
    assert not changed, (
        f"stable-baselines3 {stable_baselines3.__version__} changed what agents/slowness_ppo.py "
        "relies on (adapt it, then widen the pin in pyproject.toml):\n" + "\n".join(changed)
    )


def _first_gradients(model: SlownessPPO, coef: float) -> list[torch.Tensor]:
    """The gradients of the first minibatch step of ``model.train()`` with ``coef``; the
    parameters are restored afterwards."""
    model.slowness_coef = coef
    model.rollout_buffer.full = True  # train on the last rollout again
    grads: list[list[torch.Tensor]] = []
    hook = model.policy.optimizer.register_step_pre_hook(
        lambda *_: grads.append(
            [
                torch.zeros_like(p) if p.grad is None else p.grad.clone()
                for p in model.policy.parameters()
            ]
        )
    )
    before = [p.detach().clone() for p in model.policy.parameters()]
    np.random.seed(0)  # the same minibatch order
    model.train()
    hook.remove()
    with torch.no_grad():
        for p, b in zip(model.policy.parameters(), before, strict=True):
            p.copy_(b)
    return grads[0]


def test_the_slowness_loss_is_added_to_ppos_gradient_in_time_order():
    model = SlownessPPO(
        "CnnPolicy", DummyVecEnv([_Blobs] * 4), slowness_coef=0.5, n_steps=8, batch_size=16,
        n_epochs=1, max_grad_norm=1e9, seed=0, device="cpu",
    )  # fmt: skip
    model.set_logger(configure(None, []))
    model.learn(32)  # one rollout of 4 envs x 8 steps, one update
    with_loss, without = _first_gradients(model, 0.5), _first_gradients(model, 0.0)
    np.random.seed(0)
    first = np.random.permutation(32)[:16]  # the first minibatch, as SB3 draws it
    # what the auxiliary term's gradient should be: the rollout's features in time order
    buffer = model.rollout_buffer
    positions = np.sort(first)
    obs = torch.as_tensor(buffer.observations[positions])  # flattened env-major by get()
    env, step = np.divmod(positions, buffer.buffer_size)
    starts = buffer.episode_starts[step, env].astype(bool) | (step == 0)
    starts[1:] |= np.diff(positions) != 1
    assert starts[1:].any() and not starts[1:].all()  # some differences kept, some not
    policy = model.policy
    policy.zero_grad()
    head = policy.slowness_head  # the loss is on a linear head of 32 outputs by default
    assert head.out_features == 32 and head.in_features == policy.features_dim
    loss = slowness_loss(head(policy.extract_features(obs)), torch.as_tensor(starts))
    (0.5 * loss).backward()
    expected = [p.grad for p in policy.parameters()]
    cnn = [i for i, (n, _) in enumerate(policy.named_parameters()) if "features_extractor" in n]
    assert cnn
    for i, (a, b, e) in enumerate(zip(with_loss, without, expected, strict=True)):
        e = torch.zeros_like(a) if e is None else e
        torch.testing.assert_close(a - b, e, rtol=1e-3, atol=1e-5, msg=f"parameter {i}")
    assert any(e is not None and e.abs().sum() > 0 for e in (expected[i] for i in cnn))
    assert head.weight.grad.abs().sum() > 0  # the optimiser trains the head too
    assert any(p is head.weight for g in policy.optimizer.param_groups for p in g["params"])
    # an agent saved and loaded keeps its coefficient and its indexed buffer
    path = Path(tempfile.mkdtemp()) / "agent.zip"
    model.slowness_coef = 0.5
    model.save(path)
    again = SlownessPPO.load(path, env=DummyVecEnv([_Blobs] * 4))
    assert again.slowness_coef == 0.5 and isinstance(again.rollout_buffer, IndexedRolloutBuffer)
    torch.testing.assert_close(again.policy.slowness_head.weight, head.weight)
    assert isinstance(PPO.load(path).policy, SlownessCnnPolicy)  # plain PPO acts with it too
    # without a head (as runs before it were), the loss is on the features themselves
    bare = SlownessPPO("CnnPolicy", DummyVecEnv([_Blobs] * 4), slowness_head=0, n_steps=8,
                       batch_size=16, device="cpu")  # fmt: skip
    assert bare.policy.slowness_head is None
    bare.save(path)
    assert SlownessPPO.load(path).policy.slowness_head is None
    with pytest.raises(ValueError, match="trains a SlownessCnnPolicy"):
        SlownessPPO("MlpPolicy", DummyVecEnv([_Blobs] * 4))


def _scalars(tb_dir: Path, tag: str) -> list[tuple[int, float]]:
    logs = EventAccumulator(str(tb_dir))
    logs.Reload()
    return [(e.step, e.value) for e in logs.Scalars(tag)]


def test_online_hsfa_training_refits_on_schedule_and_resumes_between_refits(tmp_path, capsys):
    run = tmp_path / "run"
    # the first fit as early as the hSFA's 801 frames allow (rollouts of 128 steps)
    args = ["--extractor", "hsfa-online", "--refit-at", "896,1152", "--run-dir", str(run),
            "--checkpoint-every", "1024", "--no-progress"]  # fmt: skip
    train.main([*args, "--steps", "1024"])  # stops between the two fits
    saved = json.loads((run / "online.json").read_text())
    assert [r["step"] for r in saved["refits"]] == [896] and saved["window"]
    assert (run / "online_window.npz").is_file()
    # the checkpoint is evaluated with the hSFA saved beside it, and only with that one
    assert saved_online_hsfa(run, 1024) == run / "online_hsfa.pt"
    (run / "online.json").write_text(json.dumps({**saved, "steps": 896}))
    with pytest.raises(SystemExit):
        evaluate.main([str(run / "checkpoint.zip"), "--episodes", "1", "--no-random"])
    assert "is from step 896, the checkpoint from step 1,024" in capsys.readouterr().err
    (run / "online.json").write_text(json.dumps(saved))
    train.main([*args, "--steps", "1280", "--resume"])
    saved = json.loads((run / "online.json").read_text())
    # the second fit used the frames from before the resume too: 16 envs x (72 steps and the
    # two resets)
    assert [(r["step"], r["frames"]) for r in saved["refits"]] == [(896, 912), (1152, 1184)]
    assert saved["refits"][1]["residual"] is not None and not saved["window"]
    assert not (run / "online_window.npz").exists()  # freed after the last fit
    refits = _scalars(run / "tb", "online/refits")
    assert [s for s, v in refits if v == 1][0] == 896 and refits[-1] == (1280, 2.0)
    assert _scalars(run / "tb", "online/slowness")
    # the saved agent acts on pixels through the last online hSFA
    agent = PPO.load(run / "model.zip")
    hsfa = HSFA.load(run / "online_hsfa.pt")
    carried = agent.policy.features_extractor.model.state_dict()
    assert carried.keys() == hsfa.state_dict().keys()
    for key, value in hsfa.state_dict().items():
        torch.testing.assert_close(carried[key], value, msg=key)
    assert agent.num_timesteps == 1280
    result = evaluate.main([str(run), "--episodes", "1", "--no-random", "--workers", "0"])
    assert result["model"] == str(run / "model.zip") and len(result["agent"]["lengths"]) == 1
    # its features are analysed from the run folder, as an hSFA's, under their own name
    data, _ = collect("MiniWorld-StarMaze-v0", 400, seed=1, progress=False)
    write_dataset(tmp_path / "test.npz", data)
    summary = analyze.main(["--extractor", "hsfa-online", "--model", str(run), "--data",
                            str(tmp_path / "test.npz"), "--out", str(tmp_path / "an"),
                            "--per-layer", "--knn-neighbors", "5"])  # fmt: skip
    assert summary["extractor"] == "hsfa-online" and len(summary["heading_by_layer"]) == 3
    assert summary["model"] == str(run)


def test_online_and_slowness_options_are_checked(tmp_path, capsys):
    base = ["--run-dir", str(tmp_path / "r"), "--steps", "20000", "--no-progress"]
    cases = [
        (["--extractor", "naturecnn", "--refit-at", "1000"], "is for --extractor hsfa-online"),
        (["--extractor", "hsfa-online", "--refit-at", "2000,1000"], "positive and ascending"),
        (["--extractor", "hsfa-online", "--refit-at", "ten"], "comma-separated step counts"),
        (["--extractor", "hsfa-online", "--refit-at", "30000"], "ends before the online"),
        (["--extractor", "naturecnn", "--slowness-coef", "1"], "is for --extractor naturecnn-slow"),
        (["--extractor", "naturecnn-slow", "--slowness-coef", "-1"], "finite number >= 0"),
        (["--extractor", "naturecnn", "--slowness-head", "8"], "is for --extractor naturecnn-slow"),
    ]
    for extra, message in cases:
        with pytest.raises(SystemExit):
            train.main([*extra, *base])
        assert message in capsys.readouterr().err, extra
    # refused once the environment is open: the run folder keeps no monitor files
    with pytest.raises(SystemExit):
        train.main(["--extractor", "hsfa-online", "--refit-at", "100", "--paper-exact", *base])
    assert "comes before the 801 frames the hSFA needs" in capsys.readouterr().err
    assert not (tmp_path / "r" / "monitor").exists()


def _small_hsfa(shape: tuple[int, int, int]) -> HSFA:
    return HSFA(shape, [LayerConfig(6, field=(8, 8), stride=(8, 8)), LayerConfig(8)])


def test_online_state_round_trips_and_a_mismatched_save_is_refused(tmp_path):
    def wrapped(**kwargs) -> OnlineHSFAVecEnv:
        env = DummyVecEnv([_Blobs] * 4)
        env.seed(0)
        return OnlineHSFAVecEnv(env, (400, 800, 1200), architecture=_small_hsfa, **kwargs)

    online = wrapped(window=600)
    obs = online.reset()
    assert not obs.any()  # zeros before the first fit
    for _ in range(210):  # 840 steps: two fits
        obs, *_ = online.step(np.zeros(4, dtype=int))
    assert [r["step"] for r in online.refits] == [400, 800]
    assert online.refits[1]["residual"] is not None and len(online.window) == 600
    online.save_state(tmp_path)
    again = wrapped(window=600)
    again.load_state(tmp_path)
    frames = np.stack([_Blobs().reset(seed=i)[0] for i in range(5)])
    np.testing.assert_array_equal(again.features(frames), online.features(frames))
    assert again.steps == 840 and len(again.window) == 600
    for (a, starts_a), (b, starts_b) in zip(online.window, again.window, strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(starts_a, starts_b)
    # a window saved at another step than online.json names is refused, naming the folder
    meta = json.loads((tmp_path / "online.json").read_text())
    (tmp_path / "online.json").write_text(json.dumps({**meta, "steps": 820}))
    with pytest.raises(ValueError, match="online_window.npz is from another step"):
        wrapped(window=600).load_state(tmp_path)
    (tmp_path / "online.json").write_text(json.dumps({**meta, "hsfa_sha256": "0" * 64}))
    with pytest.raises(ValueError, match="is not the hSFA that online.json names"):
        wrapped(window=600).load_state(tmp_path)
    (tmp_path / "online.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"refits at \[400, 800, 1200\] and align=True, not"):
        OnlineHSFAVecEnv(DummyVecEnv([_Blobs] * 4), (400, 800), architecture=_small_hsfa,
                         window=600).load_state(tmp_path)  # fmt: skip
    with pytest.raises(ValueError, match="fewer than the .* frames the hSFA needs"):
        wrapped(window=8)
