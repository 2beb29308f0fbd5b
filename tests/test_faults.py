"""Degenerate and badly scaled data: errors that name the problem, never impossible features."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import agents
from torch_sfa import HSFA, LayerConfig, QuadraticExpansion, SlowFeatureAnalysis, default_rank_tol
from torch_sfa.io import ModelFileError


def _rank_two_mixture(n: int = 4000, dim: int = 50) -> tuple[torch.Tensor, torch.Tensor]:
    """A slow sine and white noise mixed into ``dim`` channels (rank 2), and the sine."""
    g = torch.Generator().manual_seed(0)
    t = torch.linspace(0, 50, n)
    sources = torch.stack([torch.sin(t), torch.randn(n, generator=g)], 1)
    return sources @ torch.randn(2, dim, generator=g), torch.sin(t)


def test_rank_deficient_input_is_refused_or_fitted_on_its_real_directions():
    x, slow = _rank_two_mixture()
    with pytest.raises(ValueError, match="spans only 2 of its 50 directions.*at most 2"):
        SlowFeatureAnalysis(50, 5).fit(x)
    sfa = SlowFeatureAnalysis(50, 2).fit(x)
    assert sfa.input_rank == 2
    assert (sfa.delta >= 0).all()
    y = sfa(x)
    torch.testing.assert_close(y.std(0), torch.ones(2), atol=1e-3, rtol=0)  # whitened
    assert abs(torch.corrcoef(torch.stack([y[:, 0], slow]))[0, 1]) > 0.999
    assert default_rank_tol(50) == 10 * torch.finfo(torch.float32).eps


def test_float64_input_with_a_large_offset_keeps_its_signal():
    t = torch.linspace(0, 50, 4000, dtype=torch.float64)
    g = torch.Generator().manual_seed(1)
    fast = torch.randn(4000, generator=g, dtype=torch.float64)
    x = torch.stack([torch.sin(t), fast], 1) * 1e-3 + 1e4  # float32 would round 1e-3 away
    sfa = SlowFeatureAnalysis(2, 2).fit(x)
    y = sfa(x)
    assert y.dtype == torch.float64
    assert abs(torch.corrcoef(torch.stack([y[:, 0], torch.sin(t)]))[0, 1]) > 0.999
    assert sfa.delta[0] < 0.01 and sfa.delta[1] > 1


def _small_hsfa() -> HSFA:
    return HSFA(
        (3, 60, 80),
        [LayerConfig(8, field=(5, 5), stride=(5, 5)), LayerConfig(8, field=(4, 4)), LayerConfig(8)],
    )


def test_grayscale_frames_stored_as_rgb_give_no_negative_delta(frames):
    obs, starts = frames
    gray = np.repeat(obs.mean(-1, keepdims=True).astype(np.uint8), 3, axis=-1)
    model = _small_hsfa().fit(gray, starts, progress=False)
    for layer in model.layers:
        assert (layer.reduce.delta >= 0).all() and (layer.extract.delta >= 0).all()
    # three equal channels: two thirds of layer 1's 75 patch directions are rounding only
    assert model.dropped_directions["layer 1 reduction SFA"] >= 50
    assert torch.isfinite(model(torch.from_numpy(gray[:8]).permute(0, 3, 1, 2))).all()


def test_a_model_refuses_pixels_on_another_scale(frames, tmp_path):
    obs, starts = frames
    model = _small_hsfa().fit(obs[:600], starts[:600], progress=False)
    assert model.input_max == pytest.approx(1.0, abs=1e-6)
    batch = torch.from_numpy(obs[600:608]).permute(0, 3, 1, 2)
    expected = model(batch)
    torch.testing.assert_close(model(batch.float() / 255), expected)
    with pytest.raises(
        ValueError, match="fitted on pixels in \\[0, 1\\].*divide the floats by 255"
    ):
        model(batch.float())
    model.save(tmp_path / "m.pt")
    loaded = HSFA.load(tmp_path / "m.pt")
    assert loaded.input_max == model.input_max
    with pytest.raises(ValueError, match="divide the floats by 255"):
        loaded(batch.float())


def _tiny_fitted_hsfa() -> HSFA:
    g = torch.Generator().manual_seed(0)
    walk = torch.cumsum(torch.randn(400, 1, 10, 10, generator=g), 0)
    frames = (walk - walk.min()) / (walk.max() - walk.min())
    model = HSFA((1, 10, 10), [LayerConfig(3, field=(5, 5)), LayerConfig(3)])
    return model.fit(frames, progress=False)


def test_every_damaged_model_file_is_refused_or_loads_exactly(tmp_path):
    model = _tiny_fitted_hsfa()
    path = tmp_path / "m.pt"
    model.save(path)
    data = path.read_bytes()
    probe = torch.rand(4, 1, 10, 10, generator=torch.Generator().manual_seed(1))
    expected = model(probe)
    rng = np.random.default_rng(0)
    refused = 0
    for i, bit in enumerate(rng.integers(0, 8 * len(data), 200)):
        damaged = bytearray(data)
        damaged[bit // 8] ^= 1 << (bit % 8)
        copy = tmp_path / f"d{i}.pt"
        copy.write_bytes(bytes(damaged))
        try:
            loaded = HSFA.load(copy)
        except ModelFileError as err:
            assert str(copy) in str(err)
            refused += 1
            continue
        torch.testing.assert_close(loaded(probe), expected, rtol=0, atol=0)  # padding only
    assert refused >= 50  # the rest hit bytes that torch.load does not read (zip metadata)
    for name, content in [("cut.pt", data[: len(data) // 2]), ("empty.pt", b"")]:
        (tmp_path / name).write_bytes(content)
        with pytest.raises(ModelFileError, match=name):
            HSFA.load(tmp_path / name)
    np.savez(tmp_path / "foreign.npz", x=np.zeros(3))
    with pytest.raises(ModelFileError, match="foreign.npz"):
        HSFA.load(tmp_path / "foreign.npz")


def test_model_files_from_before_checksums_still_load(tmp_path):
    model = _tiny_fitted_hsfa()
    payload = {
        "format": "torch-sfa/HSFA",
        "version": 1,
        "config": {k: v for k, v in model.config().items() if k != "input_max"},
        "state_dict": model.state_dict(),
    }
    torch.save(payload, tmp_path / "old.pt")
    loaded = HSFA.load(tmp_path / "old.pt")
    probe = torch.rand(2, 1, 10, 10)
    torch.testing.assert_close(loaded(probe), model(probe))
    assert loaded.input_max is None  # not recorded then: nothing is checked
    payload["state_dict"]["layers.0.reduce.weight"] = torch.zeros(1)
    torch.save(payload, tmp_path / "edited.pt")
    with pytest.raises(ModelFileError, match="does not describe a valid"):
        HSFA.load(tmp_path / "edited.pt")


def _edited_copy(tmp_path, model, name, config=None, state=None, version=2):
    """``model``'s file with its config or tensors edited and the checksum recomputed."""
    from torch_sfa.io import checksum

    config = {**model.config(), **(config or {})}
    tensors = {**model.state_dict(), **(state or {})}
    payload = {"format": "torch-sfa/HSFA", "version": version, "config": config,
               "state_dict": tensors, "checksum": checksum(config, tensors)}  # fmt: skip
    torch.save(payload, tmp_path / name)
    return tmp_path / name


def test_edited_model_files_with_a_valid_checksum_are_still_refused(tmp_path):
    model = _tiny_fitted_hsfa()
    nan = model.state_dict()["layers.0.reduce.weight"].clone()
    nan[0, 0] = float("nan")
    for name, edit, says in [
        ("clip.pt", {"config": {"clip": 0.0}}, "clip must be positive"),
        ("nan.pt", {"state": {"layers.0.reduce.weight": nan}}, "NaN or inf in layers.0"),
        ("version.pt", {"version": "2"}, "no valid file version"),
        ("layers.pt", {"config": {"layers": [{"n_components": 2.5}]}}, "whole number"),
    ]:
        with pytest.raises(ModelFileError, match=says):
            HSFA.load(_edited_copy(tmp_path, model, name, **edit))
    with pytest.raises(IsADirectoryError, match="it is a folder"):
        model.save(tmp_path)
    (tmp_path / "afile").write_text("")
    with pytest.raises(NotADirectoryError, match="afile is a file, not a folder"):
        model.save(tmp_path / "afile" / "m.pt")


_NAN = float("nan")
_G = torch.Generator().manual_seed(0)
_SIGNAL = torch.sin(torch.linspace(0, 30, 400))[:, None] * torch.randn(1, 4, generator=_G)
_SIGNAL = _SIGNAL + 0.1 * torch.randn(400, 4, generator=_G)  # (400, 4): a slow sine and noise

BAD_LIBRARY_CALLS = [
    ("SFA(5, -1)", lambda: SlowFeatureAnalysis(5, -1), ValueError, "n_components must be at le"),
    ("SFA(5, 2.5)", lambda: SlowFeatureAnalysis(5, 2.5), TypeError, "must be a whole number"),
    ("SFA(0, 0)", lambda: SlowFeatureAnalysis(0, 0), ValueError, "in_features must be at least"),
    ("rank_tol<0", lambda: SlowFeatureAnalysis(4, 2, rank_tol=-1), ValueError, "must be >= 0"),
    ("rank_tol nan", lambda: SlowFeatureAnalysis(4, 2, rank_tol=_NAN), ValueError, "finite"),
    ("1e30 scale", lambda: SlowFeatureAnalysis(4, 2).fit(_SIGNAL * 1e30), ValueError, "overflow"),
    ("1e-30 scale", lambda: SlowFeatureAnalysis(4, 2).fit(_SIGNAL * 1e-30), ValueError, "resolve"),
    ("nested list", lambda: SlowFeatureAnalysis(4, 2).fit(_SIGNAL.tolist()), TypeError, "nested"),
    ("strings", lambda: SlowFeatureAnalysis(1, 1).fit(np.array([["a"]] * 9)), TypeError, "real"),
    (
        "starts of 0.5",
        lambda: SlowFeatureAnalysis(4, 2).fit(_SIGNAL, torch.full((400,), 0.5)),
        ValueError,
        "bool .* or 0/1",
    ),
    (
        "weights 1e300",
        lambda: SlowFeatureAnalysis(4, 2).fit(_SIGNAL, sample_weights=np.full(400, 1e300)),
        ValueError,
        "only their ratios matter",
    ),
    ("hSFA bfloat16", lambda: _tiny_fitted_hsfa().to(torch.bfloat16), ValueError, "float32"),
    ("hSFA .half()", lambda: _tiny_fitted_hsfa().half(), ValueError, r"model\(x\)\.to"),
    ("expansion of 0", lambda: QuadraticExpansion(0), ValueError, "in_features must be at le"),
    ("degree 2.5", lambda: QuadraticExpansion(3, degree=2.5), TypeError, "degree must be a whole"),
    ("register(object())", lambda: agents.register(object()), TypeError, "takes an agents.Recipe"),
    ("forward numpy", lambda: _fitted_sfa()(_SIGNAL.numpy()), TypeError, "as_tensor"),
    ("forward wrong D", lambda: _fitted_sfa()(_SIGNAL[:, :3]), ValueError, r"\(N, \*, 4\)"),
    ("stats numpy", lambda: _stats().update(_SIGNAL.numpy()), TypeError, "float tensor"),
    ("stats wrong D", lambda: _stats().update(_SIGNAL[:, :3]), ValueError, r"\(T, \.\.\., 4\)"),
    ("stats NaN", lambda: _stats().update(_SIGNAL * float("nan")), ValueError, "NaN or inf"),
    ("PCA(5, -2)", lambda: _pca(5, -2), ValueError, "n_components must be at least 1"),
    ("PCA whiten 'no'", lambda: _pca(4, 2, whiten="no"), TypeError, "True or False"),
    ("PCA constant", lambda: _pca(4, 2).fit(torch.ones(50, 4)), ValueError, "are constant"),
    ("PCA generator", lambda: _pca(4, 2).fit(iter([_SIGNAL])), TypeError, "one-shot"),
    ("delta NaN", lambda: _delta(_SIGNAL * float("nan")), ValueError, "NaN or inf"),
    ("delta starts", lambda: _delta(_SIGNAL, torch.zeros(3, dtype=bool)), ValueError, r"\(400,\)"),
    ("loss NaN", lambda: _loss(_SIGNAL * float("nan")), ValueError, "not finite"),
    ("loss numpy", lambda: _loss(_SIGNAL.numpy()), TypeError, "float outputs"),
    ("loss weight", lambda: _loss(_SIGNAL, None, _NAN), ValueError, "decorrelation must be"),
    ("noise -1", lambda: _stats().add_noise(-1.0), ValueError, "noise std must be >= 0"),
    ("whiten 5 frames", lambda: _whitened(_SIGNAL[:5]), ValueError, "too few to whiten"),
    ("collinear", lambda: _whitened(_SIGNAL[:, [0, 0]]), ValueError, "span only 1 directions"),
    ("LayerConfig(0)", lambda: LayerConfig(0), ValueError, "n_components must be at least 1"),
    ("noise_std nan", lambda: HSFA((1, 4, 4), [LayerConfig(2)], noise_std=_NAN), ValueError, "fin"),
    ("clip 0", lambda: HSFA((1, 4, 4), [LayerConfig(2)], clip=0), ValueError, "positive"),
    ("HSFA int64", lambda: _hsfa_on(torch.zeros(2, 1, 10, 10).long()), TypeError, "uint8"),
    ("HSFA NaN", lambda: _hsfa_on(torch.full((2, 1, 10, 10), _NAN)), ValueError, "NaN or inf"),
    ("align NaN", lambda: _align_with_a_nan(), ValueError, "target features hold NaN"),
    ("expand numpy", lambda: QuadraticExpansion(3)(np.ones((2, 3))), TypeError, "as_tensor"),
    ("fields of 3-D", lambda: _patches(torch.zeros(1, 10, 10)), ValueError, r"\(N, C, H, W\) ten"),
    ("PCA ratio unfitted", lambda: _pca(4, 2).explained_variance_ratio, RuntimeError, "not fit"),
    ("top view 0 wide", lambda: _top_view(width=0), ValueError, "width must be a whole number"),
    ("CartPole floor", lambda: _floor_of("CartPole-v1"), ValueError, "not a Miniworld env"),
]  # fmt: skip


def _align_with_a_nan():
    from torch_sfa import orthogonal_alignment

    target = _SIGNAL.clone()
    target[3, 2] = _NAN
    return orthogonal_alignment(_SIGNAL, target)


def _patches(x):
    from torch_sfa.receptive_field import receptive_field

    return receptive_field(x, (5, 5), (5, 5))


def _top_view(**size):
    import envs

    return envs.top_view("MiniWorld-StarMaze-v0", **size)


def _floor_of(env_id):
    import envs

    return envs.floor_polygons(env_id)


def _hsfa_on(x):
    return _tiny_fitted_hsfa()(x)


def _fitted_sfa():
    return SlowFeatureAnalysis(4, 2).fit(_SIGNAL)


def _stats():
    from torch_sfa import SlownessStatistics

    return SlownessStatistics(4)


def _pca(*args, **kwargs):
    from torch_sfa import PrincipalComponents

    return PrincipalComponents(*args, **kwargs)


def _delta(*args):
    from torch_sfa import delta_values

    return delta_values(*args)


def _whitened(*args):
    from torch_sfa import whitened_slowness

    return whitened_slowness(*args)


def _loss(*args):
    from torch_sfa import slowness_loss

    return slowness_loss(*args)


@pytest.mark.parametrize(("case", "call", "error", "says"), BAD_LIBRARY_CALLS)
def test_bad_library_input_gets_an_error_that_names_it(case, call, error, says):
    with pytest.raises(error, match=says):
        call()


def test_inputs_on_a_tiny_scale_and_chunks_of_two_dtypes_are_refused():
    model = _tiny_fitted_hsfa()  # fitted on floats in [0, 1]
    frames = torch.rand(4, 1, 10, 10)
    with pytest.raises(ValueError, match="divided by 255 twice"):
        model(frames / 255)
    assert model(torch.zeros(4, 1, 10, 10)).shape == (4, 3)  # an all-black batch is fine
    pixels = (frames * 255).to(torch.uint8)
    fresh = HSFA((1, 10, 10), [LayerConfig(3, field=(5, 5)), LayerConfig(3)])
    with pytest.raises(ValueError, match="chunks would be on two scales"):
        fresh.fit([pixels.repeat(50, 1, 1, 1), frames.repeat(50, 1, 1, 1)], progress=False)


def test_turn_weights_refuse_actions_of_another_action_set(tmp_path):
    from envs.dataset import read_dataset

    t = 20
    np.savez(tmp_path / "walk.npz", observations=np.zeros((t, 60, 80, 3), np.uint8),
             positions=np.zeros((t, 2)), headings=np.zeros(t),
             episode_starts=np.eye(1, t, dtype=bool)[0], actions=np.full(t, 5))  # fmt: skip
    with pytest.raises(ValueError, match="records action 5 at frame 0, not one of this proj"):
        read_dataset(tmp_path / "walk.npz").turn_weights(2.0)


@pytest.mark.parametrize(
    ("options", "says"),
    [({"obs_width": 0}, "obs_width must be a whole number of pixels >= 1"),
     ({"render_mode": "human"}, "opens a window, but this process renders headless")],
)  # fmt: skip
def test_environment_options_that_cannot_work_are_refused(options, says, monkeypatch):
    import gymnasium as gym

    import envs  # noqa: F401

    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(ValueError, match=says):
        gym.make("MiniWorld-StarMaze-v0", **options)


def test_the_commands_end_a_closed_pipe_and_missing_opengl_quietly(monkeypatch, capsys):
    from envs import OpenGLUnavailableError
    from experiments.cli.interrupts import run_command

    def fails_with(error):
        def main(argv):
            raise error

        return main

    monkeypatch.setattr(sys, "argv", ["x"])
    for error, says in ((BrokenPipeError(), ""), (OpenGLUnavailableError("no EGL"), "no EGL")):
        with pytest.raises(SystemExit) as stopped:
            run_command(fails_with(error), "python -m experiments.x")
        assert stopped.value.code == 1
        assert capsys.readouterr().err.strip() == (
            f"python -m experiments.x: {says}" if says else ""
        )
    with pytest.raises(KeyError):  # anything else is a bug: its traceback is kept
        run_command(fails_with(KeyError("bug")), "python -m experiments.x")


def test_a_refused_half_dtype_leaves_the_hsfa_as_it_was():
    model = _tiny_fitted_hsfa()
    frames = torch.rand(4, 1, 10, 10)
    before = model(frames)
    with pytest.raises(ValueError, match="bfloat16"):
        model.bfloat16()
    assert {p.dtype for p in model.state_dict().values() if p.is_floating_point()} == {
        torch.float32
    }
    torch.testing.assert_close(model(frames), before, rtol=0, atol=0)
    torch.testing.assert_close(model.double()(frames.double()).float(), before)  # float64 works


def test_odd_but_valid_input_gives_the_right_answer():
    sfa = _fitted_sfa()
    expected = sfa(_SIGNAL)
    torch.testing.assert_close(sfa(_SIGNAL.half()), expected, atol=2e-2, rtol=0)  # as float32
    torch.testing.assert_close(sfa(_SIGNAL.double()).float(), expected, atol=1e-4, rtol=0)
    half = _fitted_sfa().half()  # a float16 module takes float16 input
    assert half(_SIGNAL.half()).dtype == torch.float16
    assert _tiny_fitted_hsfa()(torch.zeros(0, 1, 10, 10)).shape == (0, 3)  # an empty batch
    starts = [False] * 400
    torch.testing.assert_close(_delta(_SIGNAL, starts), _delta(_SIGNAL))  # a list of flags
    # PCA keeps a float64 signal that rides on a large offset
    plain = _pca(4, 2).fit(_SIGNAL.double()).explained_variance
    shifted = _pca(4, 2).fit(_SIGNAL.double() + 1e8).explained_variance
    torch.testing.assert_close(shifted, plain, rtol=1e-4, atol=0)


def _all_die(pids: list[int], within: float = 10.0) -> bool:
    """Whether every process in ``pids`` is gone within ``within`` seconds."""
    deadline = time.monotonic() + within
    while not all(_dead(p) for p in pids):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


def _dead(pid: int) -> bool:
    """Gone, or a zombie nobody reaped (what a killed process is until its parent waits)."""
    try:
        with open(f"/proc/{pid}/status") as status:
            return any(line.split()[1] == "Z" for line in status if line.startswith("State:"))
    except FileNotFoundError:
        return True


def _start_collection(out):
    argv = [sys.executable, "-m", "envs.collect", "--env", "MiniWorld-StarMaze-v0", "--steps",
            "400000", "--workers", "2", "--out", str(out), "--no-progress"]  # fmt: skip
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for _ in range(300):  # until both workers run and the scratch folder exists
        children = subprocess.run(
            ["pgrep", "-P", str(proc.pid)], capture_output=True, text=True
        ).stdout.split()
        if len(children) >= 3 and list(out.parent.glob(f".{out.name}.collect-*")):
            time.sleep(1.0)
            return proc, [int(c) for c in children]
        time.sleep(0.1)
    proc.kill()
    raise AssertionError("the collection did not start its workers")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the workers' PDEATHSIG")
def test_killing_a_collection_leaves_no_worker_and_no_scratch(tmp_path):
    out = tmp_path / "walk.npz"
    proc, children = _start_collection(out)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 143 and "collection stopped (SIGTERM)" in proc.stdout.read()
    assert _all_die(children)
    assert not list(tmp_path.glob(".walk.npz.collect-*")) and not out.exists()  # cleaned up

    proc, children = _start_collection(out)
    proc.kill()  # SIGKILL: nothing runs in the collector; the kernel stops its workers
    proc.wait(30)
    assert _all_die(children)
    assert len(list(tmp_path.glob(".walk.npz.collect-*"))) == 1  # left for the rerun
    (tmp_path / f".walk.npz.{proc.pid}-0a1b2c3d.tmp").write_bytes(b"half")  # as a killed write
    rerun = subprocess.run(
        [sys.executable, "-m", "envs.collect", "--env", "MiniWorld-StarMaze-v0", "--steps",
         "300", "--workers", "2", "--out", str(out), "--no-progress"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert rerun.returncode == 0 and "left by a collection that was killed" in (rerun.stdout)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".walk.npz.claim", "walk.npz"]


def test_a_second_writer_of_a_run_or_model_is_refused_at_once(tmp_path, capsys):
    from experiments import fit_hsfa, fit_pca, train
    from experiments.runs.files import claim_file, claim_run

    run = tmp_path / "runs" / "StarMazeArm_naturecnn_s0"
    with claim_run(run):  # as a training of this folder holds it
        with pytest.raises(SystemExit):
            train.main(["--extractor", "naturecnn", "--steps", "256", "--run-dir", str(run)])
    err = capsys.readouterr().err
    assert f"run folder {run} is being written by another process (pid" in err
    assert not (run / "run.json").exists()  # nothing was started

    data = tmp_path / "walk.npz"
    np.savez(
        data,
        observations=np.zeros((50, 60, 80, 3), np.uint8),
        episode_starts=np.eye(1, 50, dtype=bool)[0],
    )
    out = tmp_path / "model.pt"
    for command in (fit_hsfa, fit_pca):
        with claim_file(out):
            with pytest.raises(SystemExit):
                command.main(["--data", str(data), "--out", str(out)])
        assert f"{out} is being written by another process" in capsys.readouterr().err
    assert not out.exists()


def test_slowness_measures_refuse_what_has_no_slowness():
    from torch_sfa import delta_values, slowness_loss

    y = torch.randn(10, 3)
    starts = torch.ones(10, dtype=torch.bool)
    for measure in (delta_values, slowness_loss):
        with pytest.raises(ValueError, match="every frame after the first starts an episode"):
            measure(y, starts)
    y[:, 1] = 2.0
    with pytest.raises(ValueError, match=r"features \[1\] are constant"):
        delta_values(y)
    assert torch.isfinite(delta_values(y, normalize=False)).all()
    assert torch.isfinite(slowness_loss(y))  # a constant output is penalised, not NaN


def test_a_corrupt_run_json_is_named_and_the_other_runs_reported(tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    from experiments import report

    for name, settings in [("StarMazeArm_hsfa_s0", None), ("StarMazeArm_hsfa_s1", "{")]:
        writer = SummaryWriter(str(tmp_path / "runs" / name / "tb"))
        writer.add_scalar("rollout/ep_len_mean", 100.0, 128)
        writer.close()
        if settings is not None:
            (tmp_path / "runs" / name / "run.json").write_text(settings)
    text = report.main([str(tmp_path / "runs"), "--out", str(tmp_path / "r.md")])
    assert "StarMazeArm_hsfa_s1/run.json is unreadable (Expecting property name" in text
    assert "| StarMazeArm | hSFA | ? | 0 | 128 | ? | 100.0 |" in text  # one point: no span


def test_a_second_collection_into_the_same_file_is_refused_at_once(tmp_path):
    out = tmp_path / "walk.npz"
    first, _ = _start_collection(out)
    try:
        second = subprocess.run(
            [sys.executable, "-m", "envs.collect", "--steps", "300", "--out", str(out)],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert second.returncode == 2
        assert f"{out} is being collected by pid {first.pid}" in second.stderr
    finally:
        first.kill()
        first.wait(30)


_PCA_ANALYSIS = ["--extractor", "pca", "--model", "m.pt", "--data", "walk.npz", "--out", "o"]

BAD_COMMANDS = [  # (command, arguments, what the one-line error says)
    ("envs.collect", ["--steps", "0", "--out", "a.npz"], "--steps must be positive"),
    ("envs.collect", ["--out", "a.txt"], "--out must end in .npz"),
    ("envs.collect", ["--env", "Nope-v0", "--steps", "9", "--out", "b.npz"], "unknown environ"),
    ("envs.collect", ["--steps", "9", "--out", "/proc/x/b.npz"], "cannot create files in /proc"),
    ("experiments.fit_hsfa", ["--data", "missing.npz", "--out", "m.pt"], "no data at missing"),
    ("experiments.fit_hsfa", ["--data", "text.npz", "--out", "m.pt"], "not an .npz data file"),
    ("experiments.fit_hsfa", ["--data", "nokeys.npz", "--out", "m.pt"], "lacks ['episode_st"),
    ("experiments.fit_hsfa", ["--data", "walk.npz", "--finetune", "--out", "m.pt"], "8,010 fr"),
    ("experiments.fit_hsfa", ["--data", "walk.npz", "--held-out", "0.7", "--out", "m"], "most 0.5"),
    (
        "experiments.fit_hsfa",
        ["--data", "walk.npz", "--frames", "-5", "--out", "m.pt"],
        "at least 1",
    ),
    ("experiments.fit_hsfa", ["--data", "walk.npz", "--out", "m.pt"], "too few frames: got 50"),
    ("experiments.fit_hsfa", ["--data", "walk.npz", "--device", "cuda:7", "--out", "m.pt"], "CUDA"),
    ("experiments.fit_pca", ["--data", "walk.npz", "--components", "0", "--out", "m.pt"], "--com"),
    ("experiments.fit_pca", ["--data", "text.npz", "--out", "m.pt"], "not an .npz data file"),
    ("experiments.fit_hsfa", ["--data", "walk.npz", "--out", "old.pt"], "old.pt exists: pass --ov"),
    ("experiments.fit_pca", ["--data", "walk.npz", "--out", "old.pt"], "old.pt exists: pass --ov"),
    ("experiments.fit_pca", ["--data", "walk.npz", "--components", "99", "--out", "m.pt"], "PCA o"),
    ("experiments.train", ["--extractor", "nope"], "invalid choice: 'nope'"),
    ("experiments.train", ["--n-envs", "3"], "does not divide the rollout"),
    ("experiments.train", ["--extractor", "hsfa", "--model", "missing.pt"], "missing.pt does not"),
    ("experiments.train", ["--extractor", "hsfa", "--model", "text.npz"], "not a readable torch"),
    ("experiments.train", ["--env", "Nope-v0", "--extractor", "naturecnn"], "unknown env 'Nope"),
    ("experiments.train", ["--device", "cuda:x"], "is not a torch device"),
    ("experiments.evaluate", ["missingrun"], "no run directory or SB3 model file at missingrun"),
    ("experiments.evaluate", ["emptyrun"], "emptyrun holds no model.zip or checkpoint.zip"),
    (
        "experiments.analyze",
        ["--extractor", "hsfa", "--model", "text.npz", "--data", "walk.npz", "--out", "o"],
        "not a readable torch-sfa model file",
    ),  # fmt: skip
    (
        "experiments.analyze",
        ["--extractor", "pca", "--model", "m.pt", "--data", "missing.npz", "--out", "o"],
        "no data at missing.npz",
    ),  # fmt: skip
    ("experiments.report", ["missingruns", "--out", "r.md"], "no run folder at missingruns"),
    ("experiments.reproduce", ["--scale", "nope"], "invalid choice: 'nope'"),
    ("experiments.reproduce", ["--address", "nohost"], "is not HOST:PORT"),
    (
        "experiments.hsfa_variants",
        ["--train", "text.npz", "--test", "walk.npz", "--out", "v.json"],
        "not an .npz data file",
    ),  # fmt: skip
    ("experiments.fit_pca", ["--data", "walk.npz", "--out", "./walk.npz"], "is the data file"),
    ("experiments.evaluate", ["badrun"], "badrun/run.json is unreadable"),
    ("experiments.report", ["badruns", "--out", "r.md"], "run.json is not a run's settings"),
    ("experiments.train", ["--seed", "-1"], "a seed must be in 0 .. 2**32 - 1, got -1"),
    ("experiments.analyze", [*_PCA_ANALYSIS, "--batch-size", "0"], "must be at least 1, got 0"),
    ("experiments.reproduce", ["--cpus", "0", "--dry-run"], "--cpus: must be at least 1, got 0"),
    ("envs.collect", ["--seed", "-1", "--out", "c.npz"], "--seed must be in 0 .. 2**32 - 1"),
    ("envs.collect", ["--steps", "10" + "0" * 12, "--out", "c.npz"], "GiB of memory but this"),
    ("experiments.baselines", ["--seed", "-1"], "--seed must be in 0 .. 2**32"),
    ("experiments.report", ["badruns", "--out", "emptyrun"], "'emptyrun' is a folder"),
    ("experiments.report", ["typedruns", "--out", "r.md"], "'env' is 5, expected a str"),
    ("experiments.train", ["--run-dir", "text.npz/run"], "text.npz is a file, not a folder"),
    ("experiments.train", ["--run-dir", "/proc/r"], "cannot create files in /proc"),
    ("experiments.train", ["--extractor", "hsfa", "--model", "emptyrun"], "is a folder"),
    ("experiments.fit_hsfa", ["--data", "emptyrun", "--out", "m.pt"], "emptyrun is a folder"),
    ("experiments.report", ["nullseed", "--out", "r.md"], "'seed' is None, expected a whole"),
    ("envs.collect", ["--out", "emptyrun", "--steps", "9"], "--out must end in .npz"),
    ("envs.collect", ["--out", "text.npz/c.npz", "--steps", "9"], "text.npz is a file, not a"),
    ("envs.collect", ["--env", "CartPole-v1", "--out", "c.npz"], "is not a Miniworld environ"),
    ("experiments.evaluate", ["text.npz", "--env", "MiniWorld-StarMazeArm-v0"], "is not a Stable"),
    ("experiments.analyze", [*_PCA_ANALYSIS, "--frames", "4"], "--frames 4 is too few"),
    (
        "experiments.analyze",
        ["--extractor", "hsfa-online", "--model", "pcarun", "--data", "walk.npz", "--out", "o"],
        "pcarun is a run of the pca extractor, not of hsfa-online: pass --extractor pca",
    ),
    (
        "experiments.hsfa_variants",
        ["--train", "walk.npz", "--test", "walk.npz", "--out", "v.json", "--noise-std", "nan"],
        "must be a finite number >= 0, got nan",
    ),  # fmt: skip
    ("experiments.evaluate", ["emptyrun", "--video", "old.pt"], "name a .gif, .webp, .mp4 file"),
    ("experiments.evaluate", ["emptyrun", "--video", "old.gif"], "old.gif exists: pass --overwr"),
    ("experiments.diagnose", ["emptyrun", "--plot", "old.gif"], "name a .png, .svg or .pdf"),
    ("experiments.diagnose", ["emptyrun", "--plot", "old.png"], "old.png exists: pass --overwr"),
    ("experiments.report", ["typedruns", "--paper-rows", "hsfa,bogus"], "unknown extractor(s) b"),
    ("experiments.report", ["typedruns", "--analyses", "nowhere"], "--analyses nowhere: no such"),
    ("experiments.report", ["--variants", "text.npz"], "text.npz: not JSON"),
    ("experiments.report", ["--all"], "are not here: run it in the project's root"),
    ("experiments.evaluate", ["old.pt"], "old.pt is not a Stable-Baselines3 agent (.zip)"),
    ("experiments.evaluate", ["emptyrun", "--random-cache", "old.pt"], "old.pt is a file; name"),
    ("experiments.diagnose", ["emptyrun", "--episodes", "0"], "holds no run.json: name a run"),
    ("experiments.bench_hsfa", ["--data", "nothere.npz"], "--data nothere.npz: no such file"),
    ("experiments.bench_hsfa", ["--rounds", "0"], "must be at least 1, got 0"),
    ("experiments.train", ["--feature-scale", "0"], "must be a positive finite number, got 0"),
    ("experiments.fit_hsfa", ["--data", "walk.npz", "--out", "m.pt", "--lr", "1e-3"], "for --fin"),
    ("experiments.evaluate", ["emptyrun", "--video-episodes", "2"], "is for --video: name"),
    ("experiments.evaluate", ["pca.pt"], "pca.pt is not a Stable-Baselines3 agent (.zip)"),
    ("experiments.reproduce", ["--logs", "text.npz", "--dry-run"], "text.npz is a file; name a"),
    ("experiments.reproduce", ["--extractors", "hsfa,hsfa", "--dry-run"], "hsfa named twice"),
    (
        "experiments.hsfa_variants",
        ["--train", "walk.npz", "--test", "walk_test.npz", "--out", "v.json"],
        "gives 50 test frames, too few for the read-outs of 32 features",
    ),  # fmt: skip
    (
        "experiments.hsfa_variants",
        ["--train", "walk.npz", "--test", "./walk.npz", "--out", "v.json"],
        "is the training file: score on frames the fit has not seen",
    ),  # fmt: skip
    (
        "experiments.analyze",
        ["--extractor", "pca", "--model", "emptyrun", "--data", "walk.npz", "--out", "o"],
        "--model emptyrun is a folder: for pca, name the fitted .pt file",
    ),  # fmt: skip
]


@pytest.fixture
def bad_files(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "text.npz").write_text("not a zip")
    np.savez(tmp_path / "nokeys.npz", x=np.zeros(3))
    frames = np.random.default_rng(0).integers(0, 256, (50, 60, 80, 3), np.uint8)
    starts = np.eye(1, 50, dtype=bool)[0]
    np.savez(tmp_path / "walk.npz", observations=frames, episode_starts=starts,
             positions=np.zeros((50, 2)), headings=np.zeros(50))  # fmt: skip
    shutil.copy(tmp_path / "walk.npz", tmp_path / "walk_test.npz")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "pca.pt")  # a zip, not an agent
    (tmp_path / "old.pt").write_bytes(b"an earlier fit")
    (tmp_path / "old.gif").write_bytes(b"an earlier video")
    (tmp_path / "old.png").write_bytes(b"an earlier plot")
    (tmp_path / "emptyrun").mkdir()
    (tmp_path / "pcarun").mkdir()
    settings = {"env": "MiniWorld-StarMazeArm-v0", "extractor": "pca", "seed": 0}
    (tmp_path / "pcarun" / "run.json").write_text(json.dumps(settings))
    (tmp_path / "badrun").mkdir()
    (tmp_path / "badrun" / "model.zip").write_bytes(b"")
    (tmp_path / "badrun" / "run.json").write_text("{")
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(tmp_path / "badruns" / "StarMazeArm_hsfa_s0" / "tb"))
    writer.add_scalar("rollout/ep_len_mean", 1.0, 1)
    writer.close()
    (tmp_path / "badruns" / "StarMazeArm_hsfa_s0" / "run.json").write_text("[1]")
    typed = tmp_path / "typedruns" / "StarMazeArm_hsfa_s0"
    shutil.copytree(tmp_path / "badruns" / "StarMazeArm_hsfa_s0" / "tb", typed / "tb")
    (typed / "run.json").write_text('{"env": 5, "extractor": "hsfa", "seed": 0}')
    nulled = tmp_path / "nullseed" / "StarMazeArm_hsfa_s0"
    shutil.copytree(typed / "tb", nulled / "tb")
    (nulled / "run.json").write_text('{"env": "MiniWorld-StarMazeArm-v0", "extractor": "hsfa"}')


@pytest.mark.parametrize(
    ("field", "value", "says"),
    [
        ("headings", np.zeros((20, 2)), r"expected \(T,\) headings, got shape \(20, 2\)"),
        ("positions", np.zeros((20, 3)), r"expected \(T, 2\) positions"),
        ("episode_starts", np.zeros(19, bool), "differ in length"),
    ],
)
def test_a_data_file_with_a_field_of_another_shape_is_named(tmp_path, field, value, says):
    from envs.dataset import read_dataset

    arrays = {"observations": np.zeros((20, 6, 8, 3), np.uint8), "positions": np.zeros((20, 2)),
              "headings": np.zeros(20), "episode_starts": np.eye(1, 20, dtype=bool)[0]}  # fmt: skip
    np.savez(tmp_path / "walk.npz", **{**arrays, field: value})
    with pytest.raises(ValueError, match=says):
        read_dataset(tmp_path / "walk.npz")


@pytest.mark.parametrize(("command", "argv", "says"), BAD_COMMANDS)
def test_every_command_ends_bad_input_in_one_error_line(command, argv, says, bad_files, capsys):
    import importlib

    with pytest.raises(SystemExit) as stopped:
        importlib.import_module(command).main(argv)
    assert stopped.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"python -m {command}: error: ") and says in err[-1], err


def test_a_full_disk_is_named(bad_files, monkeypatch, capsys):
    import errno

    from envs import collect
    from torch_sfa import io

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(collect, "write_dataset", full)
    with pytest.raises(SystemExit):
        collect.main(["--steps", "60", "--out", "w.npz", "--no-progress"])
    assert "the disk of . is full: the 60 steps need up to" in capsys.readouterr().err

    from experiments import fit_pca

    monkeypatch.setattr(io.torch, "save", full)
    with pytest.raises(SystemExit):
        fit_pca.main(["--data", "walk.npz", "--components", "4", "--out", "m.pt"])
    assert "the disk of . is full; free space or write elsewhere" in capsys.readouterr().err


def _walk_video(shape: tuple[int, ...], n: int = 600, seed: int = 0) -> torch.Tensor:
    """(n, *shape) float frames in [0, 1] of a smooth random walk."""
    g = torch.Generator().manual_seed(seed)
    walk = torch.cumsum(torch.randn(n, *shape, generator=g), 0)
    return (walk - walk.min()) / (walk.max() - walk.min())


def test_a_shape_that_reads_both_ways_needs_a_layout_and_fit_and_forward_then_agree():
    frames = _walk_video((3, 3, 3))  # (T, 3, 3, 3): channels first or last?
    model = HSFA((3, 3, 3), [LayerConfig(4)])
    with pytest.raises(ValueError, match="read both as .* layout='NCHW' or layout='NHWC'"):
        model.fit(frames, progress=False)
    with pytest.raises(ValueError, match="layout must be one of NCHW, NHWC"):
        model.fit(frames, layout="CHW", progress=False)
    for layout, as_nchw in (("NCHW", frames), ("NHWC", frames.permute(0, 3, 1, 2))):
        y = model.fit(frames, layout=layout, progress=False)(as_nchw)
        torch.testing.assert_close(y.var(0), torch.ones(4), atol=0.05, rtol=0)  # unit variance
    with pytest.raises(ValueError, match=r"expected \(T, 3, 3, 3\)$"):
        HSFA((3, 3, 3), [LayerConfig(4)]).fit(frames[:, :2], layout="NHWC", progress=False)


def test_a_model_fitted_on_0_to_255_floats_refuses_uint8_pixels():
    frames = _walk_video((1, 10, 10)) * 255
    model = HSFA((1, 10, 10), [LayerConfig(3, field=(5, 5)), LayerConfig(3)]).fit(
        frames, progress=False
    )
    assert model.input_max == pytest.approx(255, rel=1e-6)
    model(frames[:4])  # as fitted
    with pytest.raises(ValueError, match="got uint8 pixels, which it divides by 255"):
        model(frames[:4].to(torch.uint8))


def test_library_errors_are_value_errors_in_the_callers_terms():
    from torch_sfa import paired_slowness

    model = _tiny_fitted_hsfa()
    with pytest.raises(ValueError, match="not orthogonal"):
        model.rotate_outputs_(2 * torch.eye(3))
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=torch.Generator().manual_seed(0)))
    before = model(_walk_video((1, 10, 10), 8, seed=1))
    model.rotate_outputs_(q)  # orthogonal: accepted, the features rotate (up to clipping)
    torch.testing.assert_close(model(_walk_video((1, 10, 10), 8, seed=1)), before @ q)

    frames = _walk_video((1, 10, 10), 8, seed=1)
    y64 = model.double()(frames)  # a network moved to float64 runs in float64
    assert y64.dtype == torch.float64
    torch.testing.assert_close(y64, (before @ q).double(), atol=1e-4, rtol=0)

    with pytest.raises(ValueError, match=r"same B transition pairs, got shapes \(4, 3\) and"):
        paired_slowness(torch.randn(4, 3), torch.randn(5, 3))

    signal = torch.randn(400, 4)
    signal[260, 1] = float("nan")
    chunks = [signal[i : i + 250] for i in range(0, 400, 250)]
    with pytest.raises(ValueError, match="first at index 260"):
        SlowFeatureAnalysis(4, 2).fit(chunks)
    with pytest.raises(ValueError, match="have weight 0 .* positive weights"):
        SlowFeatureAnalysis(4, 2).fit(torch.randn(400, 4), sample_weights=torch.zeros(400))


def _command(tmp_path, *argv):
    env = {**os.environ, "TMPDIR": str(tmp_path)}  # where multiprocessing's pymp-* would be
    return subprocess.Popen(
        [sys.executable, "-m", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env=env, cwd=tmp_path, preexec_fn=_as_from_a_terminal,
    )  # fmt: skip


def _as_from_a_terminal():
    """Ctrl-C as a terminal delivers it: a test run started in the background (``make test
    &``, some CI runners) ignores SIGINT, and its children would inherit that."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize(
    ("sig", "code", "says"),
    [
        (signal.SIGINT, 130, "interrupted (Ctrl-C)"),
        (signal.SIGTERM, 143, "stopped by SIGTERM"),
        (signal.SIGHUP, 129, "stopped by SIGHUP"),
    ],
)
def test_a_command_interrupted_while_it_works_says_so_in_one_line(tmp_path, sig, code, says):
    argv = ["experiments.baselines", "--env", "MiniWorld-StarMazeArm-v0", "--episodes", "1000"]
    proc = _command(tmp_path, *argv, "--workers", "2")
    try:
        assert proc.stdout.readline().startswith("random policy")  # past its imports
        for _ in range(600):  # until both workers run (a loaded machine starts them slowly)
            found = subprocess.run(  # the workers, not multiprocessing's resource tracker
                ["pgrep", "-P", str(proc.pid), "-f", "multiprocessing.spawn"],
                capture_output=True,
                text=True,
            )
            if len(found.stdout.split()) >= 2:
                break
            time.sleep(0.1)
        time.sleep(2.0)  # at work
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == code and "Traceback" not in err, err
    assert (
        err.strip().splitlines()[-1]
        == f"python -m experiments.baselines: {says}; nothing more was written"
    )


def test_sigterm_during_a_command_s_imports_is_one_line_too(tmp_path):
    proc = _command(tmp_path, "experiments.evaluate", "nowhere", "--episodes", "1")
    try:
        time.sleep(0.3)  # importing torch and SB3 takes seconds
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 143 and "Traceback" not in err, err
    assert "stopped by SIGTERM" in err
    assert not list(tmp_path.glob("pymp-*"))


def test_an_atomic_folder_gets_the_mode_mkdir_would_give(tmp_path):
    from experiments.runs.files import atomic_folder

    umask = os.umask(0o022)
    try:
        with atomic_folder(tmp_path / "out") as folder:
            (folder / "summary.json").write_text("{}")
    finally:
        os.umask(umask)
    assert (tmp_path / "out" / "summary.json").is_file()
    assert (tmp_path / "out").stat().st_mode & 0o777 == 0o755  # not mkdtemp's 0700


def test_odd_inputs_are_taken_or_named_in_the_caller_s_terms(tmp_path, recwarn):
    from envs.dataset import write_dataset

    signal = torch.randn(300, 3).cumsum(0).requires_grad_(True)  # a tensor that tracks grads
    SlowFeatureAnalysis(3, 2).fit(signal)
    assert not [w for w in recwarn if "requires_grad" in str(w.message)]
    from torch_sfa import paired_slowness, whitened_slowness

    y = np.random.default_rng(0).normal(size=(200, 3)).cumsum(0)  # numpy arrays work as tensors
    assert whitened_slowness(y) == pytest.approx(whitened_slowness(torch.from_numpy(y)))
    assert float(paired_slowness(y[:-1], y[1:])) > 0
    model = _tiny_fitted_hsfa()
    frames = torch.rand(400, 1, 10, 10)
    with pytest.raises(ValueError, match="fitted on non-negative inputs .* scaled to \\[-1, 1\\]"):
        model(torch.rand(2, 1, 10, 10) * 2 - 1)  # frames normalised to [-1, 1]
    with pytest.raises(ValueError, match="every frame is marked as an episode start"):
        model.finetune(frames, torch.ones(400, dtype=torch.bool), held_out=0.45, progress=False)
    arrays = {"observations": np.zeros((30, 6, 8, 3), np.uint8), "headings": np.zeros(29),
              "positions": np.zeros((30, 2)), "episode_starts": np.zeros(30, bool)}  # fmt: skip
    with pytest.raises(ValueError, match="differ in length .* nothing was written"):
        write_dataset(tmp_path / "walk.npz", arrays)
    assert not (tmp_path / "walk.npz").exists()


def test_a_run_folder_that_cannot_be_written_is_refused_before_any_step(
    tmp_path, monkeypatch, capsys
):
    import errno

    from experiments.runs import files, training
    from experiments.runs.training import TrainConfig, TrainingError

    def refused(*args, **kwargs):
        raise OSError(errno.EPERM, "Operation not permitted", str(tmp_path / "r"))

    (tmp_path / "r").mkdir()
    monkeypatch.setattr(files.tempfile, "TemporaryFile", refused)
    config = TrainConfig(extractor="naturecnn", steps=128, run_dir=tmp_path / "r", resume=True)
    with pytest.raises(TrainingError, match="cannot be written .* another --run-dir"):
        training.train(config)
    # and evaluate refuses the run before it plays an episode
    from experiments import evaluate

    settings = {"env": "MiniWorld-StarMazeArm-v0", "extractor": "naturecnn", "seed": 0}
    (tmp_path / "r" / "run.json").write_text(json.dumps(settings))
    (tmp_path / "r" / "model.zip").write_bytes(b"not read")
    with pytest.raises(SystemExit):
        evaluate.main([str(tmp_path / "r"), "--episodes", "1", "--no-random"])
    assert "r cannot be written (Operation not permitted): make it writable, or copy the run" in (
        capsys.readouterr().err
    )


def test_resuming_from_a_damaged_checkpoint_names_the_checkpoint_and_the_fix(tmp_path, monkeypatch):
    from experiments.runs import training
    from experiments.runs.files import RunFiles
    from experiments.runs.training import TrainConfig, TrainingError

    config = TrainConfig(extractor="naturecnn", steps=128, run_dir=tmp_path / "r", resume=True)
    run = RunFiles(config.run_dir)
    run.root.mkdir()
    checked = training._checked(config)
    training._resolve_rollout_defaults(checked, None)
    run.write_settings(training._settings(checked))  # what the training wrote
    run.checkpoint.write_bytes(b"")  # e.g. a disk that filled while it was copied back
    closed = []
    opened = SimpleNamespace(close=lambda: closed.append(1))
    monkeypatch.setattr(training, "_open_env", lambda *args: opened)
    with pytest.raises(TrainingError) as err:
        training.train(config)
    message = str(err.value)
    assert "checkpoint.zip cannot be resumed: SB3 cannot load it (" in message
    assert "; 0 bytes)" in message
    assert "another --run-dir" in message and "pass a run folder" not in message
    assert closed == [1]


def test_the_latest_model_is_the_agent_trained_furthest_whatever_the_files_times(tmp_path):
    import zipfile

    from experiments.runs.files import RunFiles, saved_steps

    def agent(path: Path, steps: int, mtime: float) -> None:
        with zipfile.ZipFile(path, "w") as zf:
            zf.writestr("data", json.dumps({"num_timesteps": steps}))
        os.utime(path, (mtime, mtime))

    run = RunFiles(tmp_path)
    agent(run.final, 1_000, 2e9)  # copied without its times: looks newer than the checkpoint
    agent(run.checkpoint, 2_000, 1e9)  # the run extended past its first --steps
    assert run.latest_model() == run.checkpoint
    agent(run.checkpoint, 1_000, 3e9)  # the checkpoint written at the end: the same agent
    assert run.latest_model() == run.final
    run.final.write_bytes(b"")  # unreadable: the newer file, whose loading names the fault
    os.utime(run.final, (4e9, 4e9))
    assert run.latest_model() == run.final
    with zipfile.ZipFile(run.checkpoint, "w") as zf:  # no step count an agent would have
        zf.writestr("data", json.dumps({"num_timesteps": None}))
    assert saved_steps(run.checkpoint) is None and saved_steps(run.root / "none.zip") is None
    run.checkpoint.unlink()
    assert run.latest_model() == run.final
    run.final.unlink()
    assert run.latest_model() is None
