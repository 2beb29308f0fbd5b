"""The representation analysis on synthetic features whose answers are known (no rendering)."""

from __future__ import annotations

import json
import shutil

import gymnasium as gym
import numpy as np
import pytest
import torch

from envs.dataset import RandomWalk, read_dataset
from experiments import analyze as analysis
from experiments.analysis.decoding import (
    angular_error_deg,
    box_sensitivity,
    decode_position,
    decode_room,
    heading_feature_r2,
    reconstruct_heading,
    split_index,
)
from experiments.analysis.features import agent_features_extractor, compute_features, reduce_by_pca
from experiments.registry import layout_of
from experiments.reporting.figures import TopView, heading_sectors
from experiments.reporting.records import AnalysisSummary


def _walk(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A random walk in a 10 x 10 box: headings (n,) in [0, 2 pi) and positions (n, 2)."""
    rng = np.random.default_rng(seed)
    headings = np.mod(np.cumsum(rng.choice([-np.pi / 12, 0.0, np.pi / 12], size=n)), 2 * np.pi)
    steps = 0.3 * np.stack([np.cos(headings), -np.sin(headings)], axis=1)
    positions = np.cumsum(steps, axis=0)
    positions = 10 - np.abs(np.mod(positions, 20) - 10)  # reflect into [0, 10]
    return headings, positions


def test_angular_error_wraps_around_the_circle():
    a = np.radians([359.0, 0.0, 90.0, 10.0])
    b = np.radians([1.0, 180.0, 270.0, 350.0])
    np.testing.assert_allclose(angular_error_deg(a, b), [2.0, 180.0, 180.0, 20.0], atol=1e-9)


def test_heading_from_features_that_hold_sin_and_cos_is_near_exact():
    headings, _ = _walk(4000)
    rng = np.random.default_rng(1)
    noise = rng.normal(size=(4000, 30))
    # a rotated and scaled sine/cosine pair among noise features, plus an offset
    features = np.column_stack([3 * np.sin(headings + 0.7) + 1, np.cos(headings + 0.7) - 2, noise])
    result = reconstruct_heading(features, headings)
    assert result.n_fit == 2000 and len(result.true) == 2000
    assert result.mean_error_deg < 0.5
    assert result.median_error_deg < 0.5
    np.testing.assert_allclose(result.true, headings[2000:])


def test_heading_from_pure_noise_is_off_by_about_90_degrees():
    headings, _ = _walk(6000)
    features = np.random.default_rng(2).normal(size=(6000, 32))
    result = reconstruct_heading(features, headings)
    assert 80 < result.mean_error_deg < 100
    assert 75 < result.median_error_deg < 105


def test_heading_from_a_weak_signal_lies_in_between():
    headings, _ = _walk(6000)
    rng = np.random.default_rng(3)
    signal = np.column_stack([np.sin(headings), np.cos(headings)])
    features = np.column_stack(
        [signal + rng.normal(scale=0.5, size=signal.shape), rng.normal(size=(6000, 10))]
    )
    error = reconstruct_heading(features, headings).mean_error_deg
    assert 5 < error < 60


def test_knn_reads_a_heading_code_that_a_linear_map_cannot():
    # head-direction-cell-like features: narrow bumps of the heading, which a linear map of
    # sin and cos fits poorly but neighbours in feature space resolve
    headings, _ = _walk(6000, seed=12)
    centres = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    distance_deg = angular_error_deg(headings[:, None], centres[None])  # (T, 12)
    features = np.exp(-0.5 * (distance_deg / 10.0) ** 2)
    linear = reconstruct_heading(features, headings).mean_error_deg
    knn = reconstruct_heading(features, headings, k=5).mean_error_deg
    assert knn < 0.5 and linear > 1.5


def test_regressions_are_fitted_on_the_first_part_and_scored_on_the_rest():
    # the features encode the heading in the first half and the opposite heading in the
    # second: fitted on the first half only, every evaluated heading is off by 180 degrees
    headings, _ = _walk(4000)
    encoded = headings.copy()
    encoded[2000:] += np.pi
    features = np.column_stack([np.sin(encoded), np.cos(encoded)])
    result = reconstruct_heading(features, headings, 0.5)
    np.testing.assert_allclose(result.errors_deg, 180.0, atol=1e-6)
    assert reconstruct_heading(features[:2000], headings[:2000]).mean_error_deg < 1e-6


def test_position_from_a_linear_code_and_from_noise():
    _, positions = _walk(4000)
    rng = np.random.default_rng(5)
    mixing = rng.normal(size=(2, 8))
    linear = decode_position(positions @ mixing + 0.5, positions)
    assert linear.r2_linear > 0.999 and linear.mean_error_linear < 1e-6
    assert linear.r2_knn > 0.95
    assert linear.mean_error_knn < 0.1 * linear.mean_error_constant

    noise = decode_position(rng.normal(size=(4000, 8)), positions)
    assert noise.r2_linear < 0.05 and noise.r2_knn < 0.05
    assert noise.mean_error_linear == pytest.approx(noise.mean_error_constant, rel=0.1)


def _halves(positions: np.ndarray) -> np.ndarray:
    """Rooms of the walk: 0 left of x = 3, 1 right of it (unequal: a WallGap-like split),
    and -1 (no room) in a strip around the border."""
    rooms = (positions[:, 0] > 3).astype(np.int64)
    rooms[np.abs(positions[:, 0] - 3) < 0.1] = -1
    return rooms


def test_room_from_position_features_and_from_noise():
    _, positions = _walk(4000)
    rooms = _halves(positions)
    told = decode_room(positions, rooms)
    assert told.balanced_accuracy_linear > 0.97 and told.balanced_accuracy_knn > 0.97
    assert told.rooms.tolist() == [0, 1] and told.rooms.dtype == np.int64
    assert told.chance == 0.5 and (told.recall_linear > 0.95).all()
    assert told.frames.sum() == (rooms >= 0).sum()  # the no-room frames are left out

    noise = decode_room(np.random.default_rng(9).normal(size=(4000, 8)), rooms)
    # balanced: always naming the most visited room scores 0.5, not its share of the frames
    assert abs(noise.balanced_accuracy_linear - 0.5) < 0.05
    assert abs(noise.balanced_accuracy_knn - 0.5) < 0.05


def test_room_read_out_leaves_out_rooms_seldom_visited_and_needs_two():
    _, positions = _walk(4000)
    rooms = _halves(positions)
    rooms[:3] = 7  # a passage with 3 fitting frames, fewer than the 10 neighbours
    rooms[100:150] = 8  # a room with fitting frames only
    rooms[-50:] = 9  # one with evaluation frames only
    room = decode_room(positions, rooms)
    assert room.rooms.tolist() == [0, 1] and room.chance == 0.5
    assert len(room.recall_linear) == 2 and room.frames.sum() == np.isin(rooms, [0, 1]).sum()
    with pytest.raises(ValueError, match=r"fitting part has room 0: 2,000, its evaluation"):
        decode_room(positions, np.zeros(4000, dtype=np.int64))
    with pytest.raises(ValueError, match="rows but features have"):
        decode_room(positions, rooms[:-1])


def test_box_sensitivity_measures_the_box_against_the_test_sets_spread():
    rng = np.random.default_rng(16)
    test = rng.normal(size=(500, 8))  # two frames lie 4 apart on average (sqrt(2 * 8))
    without = test[:50]
    blind = box_sensitivity(without.copy(), without, test)
    assert blind.change == 0 and blind.ratio == 0 and blind.views == 50
    assert blind.test_distance == pytest.approx(4.0, rel=0.1)
    dazzled = box_sensitivity(without + 12.0 / np.sqrt(8), without, test)  # moved 12 by the box
    assert dazzled.change == pytest.approx(12.0) and dazzled.ratio == pytest.approx(3.0, rel=0.1)
    assert np.isnan(box_sensitivity(without, without, np.ones((5, 8))).ratio)  # no spread
    with pytest.raises(ValueError, match="test features"):
        box_sensitivity(without, without, test[:, :4])


def test_knn_reads_a_place_code_that_a_linear_map_cannot():
    # place-cell-like features: Gaussian bumps around random centres
    _, positions = _walk(5000, seed=6)
    centres = np.random.default_rng(7).uniform(0, 10, size=(40, 2))
    d2 = ((positions[:, None, :] - centres[None]) ** 2).sum(-1)
    features = np.exp(-d2 / 2.0)
    result = decode_position(features, positions, k=5)
    assert result.r2_knn > 0.95
    assert result.r2_knn > result.r2_linear
    assert result.mean_error_knn < 0.5


def test_heading_feature_r2_finds_the_heading_feature():
    headings, positions = _walk(3000)
    features = np.column_stack(
        [positions[:, 0], np.sin(headings - 1.0), np.random.default_rng(8).normal(size=3000)]
    )
    r2 = heading_feature_r2(features, headings)
    assert np.argmax(r2) == 1 and r2[1] > 0.999
    assert r2[2] < 0.01


def test_heading_sectors_are_centred_on_multiples_of_60_degrees():
    degrees = np.array([0.0, 29.0, 31.0, 89.0, 91.0, 181.0, 329.0, 331.0, 359.9])
    np.testing.assert_array_equal(heading_sectors(np.radians(degrees)), [0, 0, 1, 1, 2, 3, 5, 0, 0])


def test_bad_input_gets_a_clear_error():
    headings, positions = _walk(100)
    with pytest.raises(ValueError, match="same frames"):
        reconstruct_heading(np.zeros((99, 3)), headings)
    with pytest.raises(ValueError, match="NaN"):
        reconstruct_heading(np.full((100, 3), np.nan), headings)
    with pytest.raises(ValueError, match="too few"):
        split_index(3)
    with pytest.raises(ValueError, match=r"\(T, 2\)"):
        decode_position(np.zeros((100, 3)), headings[:, None])
    with pytest.raises(ValueError, match="k must be"):
        decode_position(np.zeros((100, 3)), positions, k=500)
    few = np.random.default_rng(0).normal(size=(100, 60))  # 50 fitting rows, 61 coefficients
    for read_out in (reconstruct_heading, decode_position):
        with pytest.raises(ValueError, match="too few for a linear read-out of 60 features"):
            read_out(few, headings if read_out is reconstruct_heading else positions)


def test_reduce_by_pca_orders_components_and_fits_on_the_first_rows():
    rng = np.random.default_rng(9)
    latent = rng.normal(size=(3000, 3)) * np.array([5.0, 2.0, 1.0])
    raw = latent @ rng.normal(size=(3, 64)) + 0.01 * rng.normal(size=(3000, 64))
    reduced, ratio = reduce_by_pca(raw, fit_rows=1500, n_components=32)
    assert reduced.shape == (3000, 32) and ratio.shape == (32,)
    assert np.all(np.diff(ratio) <= 1e-6) and ratio[:3].sum() > 0.99
    np.testing.assert_allclose(reduced[:1500, :3].std(0), 1.0, atol=1e-3)  # whitened on fit rows


def test_layout_is_read_from_file_and_env_names():
    assert layout_of("data/starmaze_test.npz").name == "starmaze"
    assert layout_of("MiniWorld-StarMazeArm-v0").name == "starmaze"
    assert layout_of("fourcoloredrooms_test.npz").name == "fourcoloredrooms"
    assert layout_of("MiniWorld-WallGapEmpty-v0").name == "wallgap"
    assert layout_of("test.npz", None) is None


def test_analyze_writes_figures_and_a_summary(tmp_path):
    n = 2000
    headings, positions = _walk(n, seed=10)
    rng = np.random.default_rng(11)
    features = np.column_stack(  # the last feature is constant, as a CNN's dead unit
        [positions, np.sin(headings), np.cos(headings), rng.normal(size=(n, 4)), np.ones(n)]
    )
    starts = np.zeros(n, dtype=bool)
    starts[::500] = True
    test_set = RandomWalk(np.zeros((n, 1, 1, 3), np.uint8), positions, headings, starts)
    rooms = _halves(positions)
    views = rng.normal(size=(20, features.shape[1]))
    box = ("MiniWorld-X-v0", views + 1.0, views)
    top = TopView.around(positions)
    summary = analysis.analyze(features, test_set, tmp_path, top, "s", rooms=rooms, box_views=box)
    assert summary["box"]["change"] == pytest.approx(np.sqrt(features.shape[1]))
    assert summary["heading"]["mean_error_deg"] < 1
    room = AnalysisSummary.from_dict({"extractor": "pca", **summary}).room
    assert room.balanced_accuracy_linear > 0.95 and room.chance == 0.5
    assert room.rooms == [0, 1] and sum(room.frames) == (rooms >= 0).sum()
    assert summary["position"]["r2_linear"] > 0.99
    assert summary["heading_feature"]["feature"] in (3, 4)
    assert summary["heading_r2_per_feature"][-1] == 0  # a constant says nothing of heading
    assert len(summary["delta_values"]) == 8 and summary["constant_features"] == 1
    assert summary["whitened_slowness"] > 0
    # the positions (a walk) are slower than the noise features
    assert max(summary["delta_values"][:2]) < min(summary["delta_values"][4:])
    json.dumps(summary)  # plain data
    for name in summary["figures"].values():
        assert (tmp_path / name).stat().st_size > 1000
    one_room = analysis.analyze(features, test_set, tmp_path, TopView.around(positions), "s",
                                rooms=np.zeros(n, dtype=np.int64))  # fmt: skip
    assert one_room["room"] is None


class _ImageEnv(gym.Env):
    """A stand-in for a Miniworld task: 60 x 80 RGB observations, three actions."""

    observation_space = gym.spaces.Box(0, 255, (60, 80, 3), np.uint8)
    action_space = gym.spaces.Discrete(3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def test_a_trained_agents_cnn_features_are_read_from_its_run(tmp_path):
    from stable_baselines3 import PPO

    run = tmp_path / "runs" / "FourColoredRooms_naturecnn_s0"
    run.mkdir(parents=True)
    agent = PPO("CnnPolicy", _ImageEnv(), n_steps=16, batch_size=16, seed=0, device="cpu")
    agent.save(run / "model.zip")
    settings = {"env": "MiniWorld-FourColoredRooms-v0", "extractor": "naturecnn"}
    (run / "run.json").write_text(json.dumps({**settings, "precompute_features": False}))

    extract, info = agent_features_extractor(run)
    assert info == {
        "model": str(run / "model.zip"),
        "env": "MiniWorld-FourColoredRooms-v0",
        "extractor_class": "NatureCNN",
        "agent_steps": 0,
    }
    frames = np.random.default_rng(13).integers(0, 256, (10, 60, 80, 3), dtype=np.uint8)
    features = compute_features(extract, frames, batch_size=4)
    assert features.shape == (10, 512)
    with torch.no_grad():  # the policy's own path: channels first, scaled to [0, 1]
        x = torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255
        expected = agent.policy.features_extractor(x).double().numpy()
    np.testing.assert_allclose(features, expected, rtol=1e-5, atol=1e-6)

    (run / "run.json").write_text(
        json.dumps({"env": "x", "extractor": "hsfa", "precompute_features": True, "model": "m"})
    )
    with pytest.raises(ValueError, match="precomputed hsfa features"):
        agent_features_extractor(run)


def test_the_command_line_analyses_a_fitted_pca(tmp_path, capsys, monkeypatch):
    from agents import ImagePCA

    n = 400
    headings, positions = _walk(n, seed=14)
    rng = np.random.default_rng(15)
    # tiny frames whose brightness pattern follows the heading
    pattern = rng.uniform(0, 1, size=(2, 6, 8, 3))
    mix = 0.5 + 0.25 * (np.sin(headings)[:, None, None, None] * pattern[0])
    mix = mix + 0.25 * np.cos(headings)[:, None, None, None] * pattern[1]
    frames = np.clip(mix * 255 + rng.normal(0, 2, size=mix.shape), 0, 255).astype(np.uint8)
    data = tmp_path / "tiny_test.npz"
    starts = np.zeros(n, dtype=bool)
    starts[0] = True
    np.savez(data, observations=frames, positions=positions, headings=headings,
             episode_starts=starts, actions=np.zeros(n, dtype=np.int64))  # fmt: skip
    model = tmp_path / "tiny_pca.pt"
    ImagePCA((3, 6, 8), n_components=6).fit(frames).save(model)

    out = tmp_path / "report"
    summary = analysis.main(
        ["--extractor", "pca", "--model", str(model), "--data", str(data), "--out", str(out)]
    )
    assert json.loads((out / "summary.json").read_text()) == summary
    assert summary["env"] is None and summary["n_features"] == 6
    assert summary["heading"]["mean_error_deg"] < 10
    assert len(summary["pca_explained_variance_ratio"]) == 6
    printed = capsys.readouterr().out
    assert "heading error" in printed and "without a top view" in printed
    with np.load(out / "features.npz") as saved:
        assert saved["features"].shape == (n, 6)

    with pytest.raises(SystemExit):
        analysis.main(["--extractor", "hsfa", "--model", str(tmp_path / "missing.pt"),
                       "--data", str(data), "--out", str(out)])  # fmt: skip
    assert "fit one with" in capsys.readouterr().err
    # a folder of other files is never taken for an analysis
    other = tmp_path / "notes"
    other.mkdir()
    (other / "mine.txt").write_text("keep")
    with pytest.raises(SystemExit):
        analysis.main(["--extractor", "pca", "--model", str(model), "--data", str(data),
                       "--out", str(other), "--overwrite"])  # fmt: skip
    assert "holds files but no analysis" in capsys.readouterr().err
    assert (other / "mine.txt").read_text() == "keep"
    # an earlier analysis is replaced only with --overwrite, and only whole
    argv = ["--extractor", "pca", "--model", str(model), "--data", str(data), "--out", str(out)]
    with pytest.raises(SystemExit):
        analysis.main(argv)
    assert "holds an earlier analysis: pass --overwrite" in capsys.readouterr().err
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def killed(*args, **kwargs):
        (args[2] / "feature_maps.png").write_bytes(b"half of a new analysis")
        raise KeyboardInterrupt

    monkeypatch.setattr(analysis, "analyze", killed)
    with pytest.raises(SystemExit) as stopped:
        analysis.main([*argv, "--overwrite"])
    assert stopped.value.code == 130
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".report")) == [
        ".report.claim"
    ]  # no half-written folder left beside it


def test_per_layer_heading_of_an_hsfa_ends_in_the_features_read_out(tmp_path, capsys):
    from torch_sfa import HSFA, LayerConfig

    n = 600
    headings, positions = _walk(n, seed=16)
    rng = np.random.default_rng(17)
    pattern = rng.uniform(0, 1, size=(2, 20, 30, 3))
    mix = 0.5 + 0.25 * np.sin(headings)[:, None, None, None] * pattern[0]
    mix = mix + 0.25 * np.cos(headings)[:, None, None, None] * pattern[1]
    frames = np.clip(mix * 255 + rng.normal(0, 2, size=mix.shape), 0, 255).astype(np.uint8)
    data = tmp_path / "tiny_test.npz"
    np.savez(data, observations=frames, positions=positions, headings=headings,
             episode_starts=np.arange(n) == 0)  # fmt: skip
    layers = [LayerConfig(8, field=(10, 10), stride=(5, 5)), LayerConfig(4)]
    model = HSFA((3, 20, 30), layers).fit(frames, progress=False)
    model.save(tmp_path / "tiny_hsfa.pt")

    argv = ["--model", str(tmp_path / "tiny_hsfa.pt"), "--data", str(data)]
    summary = analysis.main(["--extractor", "hsfa", *argv, "--out", str(tmp_path / "r"),
                             "--per-layer"])  # fmt: skip
    rows = summary["heading_by_layer"]
    assert [(r["layer"], r["n_values"]) for r in rows] == [(1, 8 * 3 * 5), (2, 4)]
    # the top layer's output is the features: the same read-out as the summary's
    assert rows[-1]["mean_error_deg"] == pytest.approx(summary["heading"]["mean_error_deg"])
    assert rows[0]["mean_error_deg"] < 20  # the layer-1 outputs carry the heading pattern
    assert "heading, layer 1  from its 120 outputs" in capsys.readouterr().out
    # on 200 frames layer 1's 120 values outnumber the 100 fitting rows: read through its PCs
    few = analysis.main(["--extractor", "hsfa", *argv, "--out", str(tmp_path / "few"),
                         "--per-layer", "--frames", "200"])  # fmt: skip
    first, top = few["heading_by_layer"]
    assert first["principal_components"] == 98 and "principal_components" not in top
    assert first["mean_error_deg"] < 30
    assert "from its 120 outputs (their 98 leading principal components)" in (
        capsys.readouterr().out
    )

    with pytest.raises(SystemExit):
        analysis.main(["--extractor", "pca", *argv, "--out", str(tmp_path / "p"), "--per-layer"])
    assert "--per-layer reads the layers of an hSFA, not of pca" in capsys.readouterr().err


def test_frames_collected_with_the_box_are_flagged(tmp_path, capsys):
    n = 5
    arrays = dict(observations=np.zeros((n, 6, 8, 3), np.uint8), positions=np.zeros((n, 2)),
                  headings=np.zeros(n), episode_starts=np.ones(n, bool))  # fmt: skip
    cases = {
        "box": dict(
            env_id=np.array("MiniWorld-WallGap-v0"), seed=np.array(3), has_target=np.array(True)
        ),
        "box, no id": dict(has_target=np.array(True)),
        "empty": dict(env_id=np.array("MiniWorld-WallGapEmpty-v0"), has_target=np.array(False)),
        "unchecked": {},  # collected before the entries existed
    }
    errors = {}
    for name, meta in cases.items():
        path = tmp_path / f"{name}.npz"
        np.savez(path, **arrays, **meta)
        read_dataset(path, fields=("observations", "episode_starts"))
        assert len(read_dataset(path)) == n
        errors[name] = capsys.readouterr().err
    assert errors["box"].count("collected in MiniWorld-WallGap-v0, which places the red box") == 2
    assert "python -m envs.collect --env MiniWorld-WallGapEmpty-v0 --seed 3" in errors["box"]
    assert "an environment with a target" in errors["box, no id"]
    assert "the target-free variant of its layout" in errors["box, no id"]
    assert errors["empty"] == errors["unchecked"] == ""


def turn_weights(actions, weight, starts=None):
    return RandomWalk(actions=actions, episode_starts=starts).turn_weights(weight)


def test_turn_weights_mark_the_frames_a_turn_reached():
    actions = np.array([2, 0, 1, 0, 2, 0])  # 0, 1 turn; 2 moves forward
    starts = np.array([1, 0, 0, 0, 1, 0], bool)
    # frame t + 1 is reached by actions[t]; frame 4 was reached by a reset, not by its turn
    np.testing.assert_array_equal(turn_weights(actions, 0.1, starts), [1, 1, 0.1, 0.1, 1, 1])
    np.testing.assert_array_equal(turn_weights(actions, 0.1), [1, 1, 0.1, 0.1, 0.1, 1])
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="turn weight must be a positive number"):
            turn_weights(actions, bad)


def test_fit_hsfa_asks_for_actions_when_weighting_turns(tmp_path, capsys):
    from experiments import fit_hsfa

    path = tmp_path / "frames.npz"
    frames = np.zeros((4, 60, 80, 3), np.uint8)
    np.savez(path, observations=frames, episode_starts=np.zeros(4, bool))
    out = ["--out", str(tmp_path / "m.pt")]
    cases = {
        "records no actions, which turn weights (--turn-weight) need": [
            "--data",
            str(path),
            "--turn-weight",
            "0.1",
        ],
        "--turn-weight must be a positive number": ["--data", str(path), "--turn-weight", "0"],
        "no data at": ["--data", str(tmp_path / "missing.npz")],
    }
    for message, argv in cases.items():
        with pytest.raises(SystemExit):
            fit_hsfa.main([*argv, *out])
        assert message in capsys.readouterr().err
    assert not (tmp_path / "m.pt").exists()


def test_hsfa_variants_fit_each_turn_weight_once(tmp_path, monkeypatch):
    from experiments import hsfa_variants

    t = 80  # enough for the read-outs of 32 features
    rng = np.random.default_rng(0)
    data = dict(
        observations=np.zeros((t, 60, 80, 3), np.uint8),
        positions=rng.normal(size=(t, 2)),
        headings=rng.uniform(0, 2 * np.pi, t),
        episode_starts=np.eye(1, t, dtype=bool)[0],
        actions=rng.integers(0, 3, t),
    )
    np.savez(tmp_path / "walk.npz", **data)
    fitted = []

    def fake_fit(frames, starts, noise, components, seed, weights):
        fitted.append(weights)
        return None

    monkeypatch.setattr(hsfa_variants, "fit_variant", fake_fit)
    monkeypatch.setattr(hsfa_variants, "compute_features", lambda model, x, desc: np.zeros((t, 2)))
    keys = ("heading_mean_error_deg", "heading_median_error_deg", "heading_knn_mean_error_deg")
    scores = dict.fromkeys((*keys, "position_r2_linear", "position_r2_knn"), 0.0)
    monkeypatch.setattr(hsfa_variants, "score", lambda features, test: scores)
    walk, out = str(tmp_path / "walk.npz"), tmp_path / "variants.json"
    test = shutil.copy(walk, tmp_path / "test.npz")  # another file: the same frames will do
    argv = ["--train", walk, "--test", str(test), "--out", str(out), "--turn-weight", "1", "0.1"]
    hsfa_variants.main(argv)
    assert fitted[0] is None  # weight 1: the paper's fit
    expected = turn_weights(data["actions"], 0.1, data["episode_starts"])
    np.testing.assert_array_equal(fitted[1], expected)
    assert [r["turn_weight"] for r in json.loads(out.read_text())] == [1.0, 0.1]
    hsfa_variants.main(argv)  # both done already: nothing is fitted again
    assert len(fitted) == 2


def test_the_held_out_share_grows_where_a_tenth_is_too_few_frames():
    from experiments.hsfa_variants import held_out_share
    from torch_sfa import HSFA

    paper = HSFA.paper()
    assert held_out_share(paper, 80_000) == held_out_share(paper, 10_000) == 0.1
    assert held_out_share(paper, 5_000) == 0.17  # 801 frames to score 32 features on
    with pytest.raises(ValueError, match="too few frames for a held-out split"):
        held_out_share(paper, 1_500)


def test_hsfa_variants_finetune_fits_on_the_first_90_percent_and_scores_both(tmp_path, monkeypatch):
    from experiments import hsfa_variants
    from experiments.reporting.records import FinetuneComparison
    from torch_sfa.finetune import FinetuneResult

    t = 40
    rng = np.random.default_rng(0)
    data = dict(
        observations=rng.integers(0, 255, (t, 60, 80, 3), dtype=np.uint8),
        positions=rng.normal(size=(t, 2)),
        headings=rng.uniform(0, 2 * np.pi, t),
        episode_starts=np.eye(1, t, dtype=bool)[0],
    )
    np.savez(tmp_path / "walk.npz", **data)
    calls = []

    class Fitted:
        def finetune(self, frames, starts, **kwargs):
            calls.append(("finetune", len(frames), kwargs["max_seconds"]))
            self.finetune_result = FinetuneResult(
                steps=7, seconds=1.5, stopped="patience", held_out_before=0.2, held_out_best=0.1
            )

    def fake_fit(frames, starts, noise, components, seed, weights):
        calls.append(("fit", len(frames)))
        return Fitted()

    monkeypatch.setattr(hsfa_variants, "fit_variant", fake_fit)
    monkeypatch.setattr(hsfa_variants, "held_out_share", lambda model, n: 0.1)  # for 30 frames
    monkeypatch.setattr(hsfa_variants, "compute_features", lambda model, x, desc: np.zeros((t, 2)))
    n_scores = iter(range(10))
    keys = ("heading_mean_error_deg", "heading_median_error_deg", "heading_knn_mean_error_deg",
            "position_r2_linear", "position_r2_knn")  # fmt: skip
    monkeypatch.setattr(
        hsfa_variants,
        "score",
        lambda f, test: {**dict.fromkeys(keys, 0.0), "test_whitened_slowness": next(n_scores)},
    )
    walk, out = str(tmp_path / "walk.npz"), tmp_path / "variants.json"
    test = shutil.copy(walk, tmp_path / "test.npz")  # another file: the same frames will do
    argv = ["--train", walk, "--test", str(test), "--out", str(out), "--frames", "30",
            "--components", "4", "--finetune", "--max-minutes", "2"]  # fmt: skip
    hsfa_variants.main(argv)
    assert calls == [("fit", 27), ("finetune", 30, 120.0)]  # held out: the last 3 of 30
    (row,) = json.loads(out.read_text())
    assert row["finetune"] is True and row["frames"] == 30 and row["held_out"] == 0.1
    assert row["test"] == str(test) and row["test_frames"] == t and "fit_seconds" in row
    assert FinetuneComparison.read_all(out)[0].finetuned == row["finetuned"]  # as report reads it
    assert row["closed_form"]["test_whitened_slowness"] == 0
    assert row["finetuned"]["test_whitened_slowness"] == 1
    assert row["finetune_seconds"] == 1.5 and row["finetune_result"]["steps"] == 7
    assert row["machine"] and row["threads"] >= 1
    hsfa_variants.main(argv)  # done already
    hsfa_variants.main(argv[:-3] + ["--max-minutes", "2"])  # the closed form alone is another
    assert calls[2:] == [("fit", 30)]
