"""Hierarchical SFA: fitting, invariances, persistence and error messages."""

import copy

import numpy as np
import pytest
import torch

from torch_sfa import HSFA, LayerConfig, NotFittedError

SHAPE = (3, 20, 30)


def small_network(**kw) -> HSFA:
    """Two layers with receptive fields and a fully connected top, on 20 x 30 frames."""
    layers = [
        LayerConfig(8, field=(10, 10), stride=(5, 5)),  # -> 8 x 3 x 5
        LayerConfig(8, field=(3, 3), stride=(1, 2)),  # -> 8 x 1 x 2
        LayerConfig(4),
    ]
    return HSFA(SHAPE, layers, **kw)


def moving_blob_video(t: int = 2500, seed: int = 0):
    """uint8 (T, H, W, C) frames of a blob drifting slowly left and right, and its position."""
    rng = np.random.default_rng(seed)
    steps = np.cumsum(rng.normal(0, 0.02, t))
    position = 15 + 11 * np.sin(0.004 * np.arange(t) * 2 * np.pi + steps)
    cols = np.arange(SHAPE[2])
    rows = np.arange(SHAPE[1])[:, None]
    blob = np.exp(-((cols[None, None] - position[:, None, None]) ** 2) / 8 - (rows - 10) ** 2 / 30)
    colour = np.array([1.0, 0.6, 0.2])
    frames = 30 + 200 * blob[..., None] * colour + rng.normal(0, 8, (t, *SHAPE[1:], 3))
    return np.clip(frames, 0, 255).astype(np.uint8), position


@pytest.fixture(scope="module")
def blob():
    return moving_blob_video()


@pytest.fixture(scope="module")
def fitted(blob):
    frames, _ = blob
    return small_network().fit(frames, progress=False)


def features(model, frames):
    with torch.no_grad():
        return model(torch.from_numpy(frames).permute(0, 3, 1, 2)).numpy()


def test_paper_architecture_shapes():
    model = HSFA.paper()
    assert [layer.out_shape for layer in model.layers] == [(32, 11, 15), (32, 5, 5), (32,)]
    assert [layer.reduce.in_features for layer in model.layers] == [300, 288, 800]
    assert model.layers[0].extract.in_features == 560
    assert not model.is_fitted


def test_recovers_position_of_moving_pattern(fitted, blob):
    frames, position = blob
    held_out, pos = moving_blob_video(t=800, seed=1)
    y = features(fitted, held_out)
    best = max(abs(np.corrcoef(y[:, k], pos)[0, 1]) for k in range(y.shape[1]))
    assert best > 0.9
    assert torch.all(fitted.delta_values[1:] >= fitted.delta_values[:-1])


def test_layer_outputs_feed_each_other_and_end_in_the_features(fitted, blob):
    frames, _ = blob
    x = torch.from_numpy(frames[:40]).permute(0, 3, 1, 2)
    with torch.no_grad():
        outputs = fitted.layer_outputs(x)
        assert [tuple(y.shape[1:]) for y in outputs] == [(8, 3, 5), (8, 1, 2), (4,)]
        torch.testing.assert_close(outputs[-1], fitted(x))
        torch.testing.assert_close(fitted.layers[1](outputs[0]), outputs[1])
    with pytest.raises(NotFittedError):
        small_network().layer_outputs(x)


def test_channels_last_view_and_chunks_give_the_same_fit(blob, fitted):
    frames, _ = blob
    chw = torch.from_numpy(frames).permute(0, 3, 1, 2)  # a strided view, never copied whole
    again = small_network().fit(chw, progress=False, batch_size=300)
    chunks = small_network().fit([frames[:1000], frames[1000:]], progress=False)
    x = chw[:64]
    with torch.no_grad():
        torch.testing.assert_close(again(x), fitted(x), atol=1e-3, rtol=0)
        torch.testing.assert_close(chunks(x), fitted(x), atol=1e-3, rtol=0)


def test_sampled_noise_agrees_with_its_expectation(blob, fitted):
    frames, _ = blob
    sampled = small_network().fit(frames, sampled_noise=True, seed=3, progress=False)
    a, b = features(fitted, frames[:500]), features(sampled, frames[:500])
    assert abs(np.corrcoef(a[:, 0], b[:, 0])[0, 1]) > 0.99


def test_batch_size_invariance_and_gradients(fitted, blob):
    frames, _ = blob
    x = torch.from_numpy(frames[:37]).permute(0, 3, 1, 2)
    with torch.no_grad():
        whole = fitted(x)
        for bs in (1, 5, 16):
            parts = torch.cat([fitted(x[i : i + bs]) for i in range(0, len(x), bs)])
            torch.testing.assert_close(parts, whole, atol=1e-4, rtol=0)
    assert whole.dtype == torch.float32 and whole.shape == (37, 4)
    many = torch.from_numpy(frames[:700]).permute(0, 3, 1, 2)  # large-batch code paths
    with torch.no_grad():
        parts = torch.cat([fitted(many[i : i + 16]) for i in range(0, len(many), 16)])
        torch.testing.assert_close(fitted(many), parts, atol=1e-4, rtol=0)
    # uint8 pixels and floats in [0, 1] are the same input
    torch.testing.assert_close(fitted(x.float() / 255).detach(), whole)
    # differentiable: by input, and by the fitted weights once they are made trainable
    xf = (x.float() / 255).requires_grad_()
    fitted(xf).pow(2).sum().backward()
    assert xf.grad is not None and xf.grad.abs().sum() > 0
    assert not any(p.requires_grad for p in fitted.parameters())


def test_patch_and_convolution_paths_agree_and_follow_the_weights(fitted, blob):
    frames, _ = blob
    x = torch.from_numpy(frames[:9]).permute(0, 3, 1, 2)
    layer = fitted.layers[0]
    with torch.no_grad():
        patches = layer(x.float() / 255)  # small batch: copied patches, one matrix product
        layer.patch_copy_limit = 0  # the same batch as a convolution
        try:
            torch.testing.assert_close(layer(x.float() / 255), patches, atol=1e-4, rtol=0)
        finally:
            del layer.patch_copy_limit
        before = fitted(x)
        other = small_network().fit(frames[::-1].copy(), progress=False)
        state = {k: v.clone() for k, v in fitted.state_dict().items()}
        try:  # weights loaded in place replace the cached re-laid-out copies
            fitted.load_state_dict(other.state_dict())
            torch.testing.assert_close(fitted(x), other(x), atol=0, rtol=0)
            assert not torch.allclose(fitted(x), before)
        finally:
            fitted.load_state_dict(state)
        torch.testing.assert_close(fitted(x), before, atol=0, rtol=0)


def test_save_load_round_trip(fitted, blob, tmp_path):
    frames, _ = blob
    path = tmp_path / "model.pt"
    fitted.save(path)
    payload = torch.load(path, weights_only=True)  # tensors and plain data only
    assert payload["config"]["layers"][0]["field"] == [10, 10]
    loaded = HSFA.load(path)
    assert loaded.config() == fitted.config()
    x = torch.from_numpy(frames[:10]).permute(0, 3, 1, 2)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x), fitted(x), atol=0, rtol=0)
    assert [p.name for p in tmp_path.iterdir()] == ["model.pt"]  # no temporary file left
    on_meta = HSFA.load(path, map_location="meta")  # built on the CPU, then moved
    assert {b.device.type for b in on_meta.buffers()} == {"meta"}


def test_load_rejects_other_files(tmp_path, fitted):
    text = tmp_path / "notes.pt"
    text.write_text("not a model")
    with pytest.raises(ValueError, match="not a readable torch-sfa model file"):
        HSFA.load(text)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(ValueError, match="not a torch-sfa/HSFA file"):
        HSFA.load(other)
    torch.save(torch.nn.Linear(2, 2), other)  # a whole module, pickled
    with pytest.raises(ValueError, match="holds pickled Python objects .* model.save"):
        HSFA.load(other)
    newer = tmp_path / "newer.pt"
    fitted.save(newer)
    payload = torch.load(newer, weights_only=True)
    payload["version"] = 99
    torch.save(payload, newer)
    with pytest.raises(ValueError, match="version 99.*upgrade"):
        HSFA.load(newer)
    with pytest.raises(FileNotFoundError):
        HSFA.load(tmp_path / "missing.pt")


def test_bad_input_errors(fitted, blob):
    frames, _ = blob
    with pytest.raises(ValueError, match=r"layer 1: .*\(20 - 10\) / 4 \+ 1 = 3.5"):
        HSFA(SHAPE, [LayerConfig(8, field=(10, 10), stride=(4, 5)), LayerConfig(4)])
    with pytest.raises(ValueError, match="last layer must be fully connected"):
        HSFA(SHAPE, [LayerConfig(8, field=(10, 10), stride=(5, 5))])
    with pytest.raises(NotFittedError, match="not fitted"):
        small_network()(torch.zeros(1, *SHAPE))
    with pytest.raises(ValueError, match=r"input of shape \(N, 3, 20, 30\).*channels-last"):
        fitted(torch.zeros(2, 20, 30, 3))
    with pytest.raises(ValueError, match="batch axis"):
        fitted(torch.zeros(*SHAPE))
    with pytest.raises(ValueError, match=r"do not fit this network.*\(T, 3, 20, 30\)"):
        small_network().fit(np.zeros((100, 1, 20, 30), np.uint8), progress=False)
    nan = frames[:2000].astype(np.float32) / 255
    nan[1234, 3, 4, 0] = np.nan
    with pytest.raises(ValueError, match="NaN or inf.*frame 1234"):
        small_network().fit(nan, progress=False)
    with pytest.raises(ValueError, match=r"too few frames: got 12, .* at least 37"):
        small_network().fit(frames[:12], progress=False)
    assert HSFA.paper().min_frames() == 801  # the top layer's 800-dimensional input
    with pytest.raises(TypeError, match="one-shot iterator"):
        small_network().fit(iter([frames]), progress=False)
    with pytest.raises(ValueError, match="episode_starts must have shape"):
        small_network().fit(frames, np.zeros(3, bool), progress=False)


def test_torch_sfa_works_without_the_rl_extras(tmp_path):
    """The library's own requirements are torch, numpy, einops and tqdm (pyproject's rl extra
    holds the rest): with SB3, gymnasium, Miniworld, TensorBoard, matplotlib and scikit-learn
    unimportable, it still imports, fits, saves and loads."""
    import subprocess
    import sys

    code = f"""
import sys
BLOCKED = ("stable_baselines3", "gymnasium", "miniworld", "tensorboard", "matplotlib", "sklearn",
           "pyglet", "agents", "envs", "experiments")
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{{name}} is blocked")
sys.meta_path.insert(0, Block())
import torch
from torch_sfa import HSFA, LayerConfig
frames = torch.rand(200, 1, 10, 10, generator=torch.Generator().manual_seed(0))
model = HSFA((1, 10, 10), [LayerConfig(3, field=(5, 5)), LayerConfig(2)]).fit(frames)
model.save({str(tmp_path / "m.pt")!r})
assert torch.equal(HSFA.load({str(tmp_path / "m.pt")!r})(frames), model(frames))
print("ok", sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED))
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[-2:] == ["ok", "[]"]


def test_folded_weights_follow_training_freezing_and_loading(fitted, blob):
    frames, _ = blob
    x = torch.from_numpy(frames[:6]).permute(0, 3, 1, 2)
    model = copy.deepcopy(fitted).requires_grad_(True)
    optimizer = torch.optim.SGD(model.parameters(), lr=1e-3)
    before = model(x).detach()
    model(x).pow(2).mean().backward()
    optimizer.step()
    trained = model(x).detach()  # trainable weights are folded in the forward itself
    assert not torch.allclose(trained, before)
    with torch.no_grad():
        torch.testing.assert_close(model(x), trained, atol=0, rtol=0)
        model.requires_grad_(False)  # freezing folds the trained weights into the buffers
        torch.testing.assert_close(model(x), trained, atol=1e-5, rtol=0)
        for layer in model.layers:  # frozen weights written in place are folded again
            layer.extract.weight.mul_(1.1)
        scaled = copy.deepcopy(model)
        for layer in scaled.layers:
            layer.fold_weights()
        torch.testing.assert_close(model(x), scaled(x), atol=0, rtol=0)
        assert not torch.allclose(model(x), trained)
        reloaded = small_network()
        assert not reloaded.is_fitted
        reloaded.load_state_dict(model.state_dict())  # loading folds, and sets is_fitted
        assert reloaded.is_fitted and isinstance(reloaded.layers[0].reduce.is_fitted, bool)
        torch.testing.assert_close(reloaded(x), model(x), atol=1e-5, rtol=0)
    assert "layers.0.folded" not in model.state_dict()  # derived, never saved


def test_compiled_forward_has_no_graph_break_and_matches_eager(fitted, blob):
    frames, _ = blob
    x = torch.from_numpy(frames[:8]).permute(0, 3, 1, 2)
    # dynamo's trace and AOTAutograd's, without inductor's C++ build (seconds, not tens):
    # a graph break raises
    compiled = torch.compile(fitted, fullgraph=True, backend="aot_eager")
    with torch.no_grad():
        eager = fitted(x)
        try:
            out = compiled(x)
        except Exception as err:  # no C++ compiler or an unsupported platform
            from torch._dynamo.exc import Unsupported

            if isinstance(err, Unsupported):
                raise
            pytest.skip(f"torch.compile is unavailable here: {type(err).__name__}: {err}")
    torch.testing.assert_close(out, eager, atol=1e-5, rtol=0)


def test_finetune_makes_held_out_outputs_slower_and_is_saved(fitted, blob, tmp_path):
    from torch_sfa import whitened_slowness

    frames, _ = blob
    starts = np.arange(len(frames)) % 500 == 0  # five episodes
    model = copy.deepcopy(fitted)
    result = model.finetune(frames, starts, max_steps=60, eval_every=20, progress=False)
    assert result is model and model.finetune_result.steps > 0
    r = model.finetune_result
    assert r.held_out_best < r.held_out_before and r.best_step > 0
    # the kept weights score what the history says, and the top SFA is whitened again
    cut = len(frames) - round(0.1 * len(frames))
    held = torch.from_numpy(frames[cut:]).permute(0, 3, 1, 2)
    with torch.no_grad():
        y = model(held)
        assert abs(whitened_slowness(y) - r.held_out_refit) < 1e-6 * max(1, r.held_out_refit)
        train = model(torch.from_numpy(frames[:cut]).permute(0, 3, 1, 2))
    torch.testing.assert_close(train.std(0), torch.ones(4), atol=0.05, rtol=0)
    assert torch.all(model.delta_values[1:] >= model.delta_values[:-1])
    assert not any(p.requires_grad for p in model.parameters())
    model.save(tmp_path / "tuned.pt")
    loaded = HSFA.load(tmp_path / "tuned.pt")
    assert loaded.finetune_result == model.finetune_result
    torch.testing.assert_close(loaded(held), y)


def test_whitening_again_keeps_the_outputs_span_and_their_slowness(fitted, blob):
    from torch_sfa import whitened_slowness
    from torch_sfa.finetune import _Video, finetune, refit_top, rewhiten_top

    frames, _ = blob
    starts = np.arange(len(frames)) % 500 == 0
    model = copy.deepcopy(fitted)
    top = model.layers[-1].extract
    with torch.no_grad():  # as fine-tuning leaves them: mixed, no longer white
        mix = torch.eye(4) + 0.5 * torch.randn(4, 4, generator=torch.Generator().manual_seed(0))
        top.weight.copy_(mix.to(top.weight) @ top.weight)
    model.layers[-1].fold_weights()
    video, cut = _Video(frames, starts, model.input_shape, None), 900
    x = torch.from_numpy(frames).permute(0, 3, 1, 2)
    with torch.no_grad():
        before = whitened_slowness(model(x[cut:]))
        rewhitened, refitted = copy.deepcopy(model), copy.deepcopy(model)
        rewhiten_top(rewhitened, video, cut, torch.device("cpu"))
        refit_top(refitted, video, cut, torch.device("cpu"))
        y = rewhitened(x[:cut])
        assert abs(whitened_slowness(rewhitened(x[cut:])) - before) < 1e-3 * before
        assert whitened_slowness(refitted(x[cut:])) != pytest.approx(before, rel=1e-3)
    torch.testing.assert_close(y.std(0), torch.ones(4), atol=0.05, rtol=0)
    assert torch.all(rewhitened.delta_values[1:] >= rewhitened.delta_values[:-1])
    with pytest.raises(ValueError, match="refit must be True, 'whiten', 'sfa' or False"):
        finetune(copy.deepcopy(fitted), frames, starts, refit="pca", progress=False)


@pytest.mark.parametrize("lr", [1e3, 1e30])  # singular whitening; NaN outputs
def test_finetune_refuses_what_it_cannot_do_and_restores_the_weights(fitted, blob, lr):
    frames, _ = blob
    starts = np.arange(len(frames)) % 500 == 0
    with pytest.raises(NotFittedError, match="call fit"):
        small_network().finetune(frames, starts)
    with pytest.raises(ValueError, match="too few frames for a held-out split"):
        copy.deepcopy(fitted).finetune(frames[:40], starts[:40], progress=False)
    model = copy.deepcopy(fitted)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(ValueError, match="non-finite .* restored"):
        model.finetune(frames, starts, lr=lr, max_steps=20, progress=False)
    for k, v in model.state_dict().items():
        torch.testing.assert_close(v, before[k], atol=0, rtol=0)
    assert not any(p.requires_grad for p in model.parameters())
