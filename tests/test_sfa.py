"""Linear SFA, the statistics behind it, expansion and receptive fields."""

import numpy as np
import pytest
import scipy.linalg
import torch

from torch_sfa import (
    NotFittedError,
    QuadraticExpansion,
    SlowFeatureAnalysis,
    SlownessStatistics,
    delta_values,
    expanded_features,
    output_grid,
    receptive_field,
)
from torch_sfa.statistics import symmetric_gram


def mixed_sinusoids(t: int = 4000, dim: int = 6, seed: int = 0):
    """A random linear mixture of sinusoids of increasing frequency, plus the sources."""
    rng = np.random.default_rng(seed)
    time = np.linspace(0, 2 * np.pi, t)
    freqs = np.arange(1, dim + 1) * 3.0 + rng.uniform(0, 1, dim)
    sources = np.sin(np.outer(time, freqs) + rng.uniform(0, 2 * np.pi, dim))
    mixing = rng.normal(size=(dim, dim))
    return (sources @ mixing).astype(np.float32), sources


def test_recovers_slowest_source():
    x, sources = mixed_sinusoids()
    y = SlowFeatureAnalysis(6, 3).fit(x)(torch.from_numpy(x)).numpy()
    assert abs(np.corrcoef(y[:, 0], sources[:, 0])[0, 1]) > 0.99
    assert abs(np.corrcoef(y[:, 1], sources[:, 1])[0, 1]) > 0.99


def test_agrees_with_scipy_generalized_eigensolver():
    x, _ = mixed_sinusoids(dim=8, seed=1)
    x64 = x.astype(np.float64)
    xc = x64 - x64.mean(0)
    cov = xc.T @ xc / len(x)
    d = np.diff(x64, axis=0)
    dcov = d.T @ d / len(d)
    evals, evecs = scipy.linalg.eigh(dcov, cov)  # C_dot w = lambda C w, ascending
    sfa = SlowFeatureAnalysis(8, 4).fit(x)
    np.testing.assert_allclose(sfa.delta.numpy(), evals[:4], rtol=1e-4)
    ours = sfa(torch.from_numpy(x)).double().numpy()
    ref = xc @ evecs[:, :4]
    for k in range(4):
        assert abs(np.corrcoef(ours[:, k], ref[:, k])[0, 1]) > 0.9999


def test_outputs_are_white_and_ordered_on_training_data():
    x, _ = mixed_sinusoids(dim=10, seed=2)
    sfa = SlowFeatureAnalysis(10, 10).fit(x)
    y = sfa(torch.from_numpy(x)).double()
    assert y.mean(0).abs().max() < 1e-3
    cov = torch.cov(y.T, correction=0)
    assert (cov - torch.eye(10, dtype=cov.dtype)).abs().max() < 1e-3
    assert torch.all(sfa.delta[1:] >= sfa.delta[:-1])
    # the delta values are the outputs' mean squared differences
    torch.testing.assert_close(delta_values(y), sfa.delta.double(), rtol=1e-3, atol=1e-6)


def test_invariant_to_affine_maps_of_the_input():
    x, _ = mixed_sinusoids(dim=5, seed=3)
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 5)) + 3 * np.eye(5)
    b = rng.normal(size=5) * 10
    x2 = (x.astype(np.float64) @ a + b).astype(np.float32)
    y1 = SlowFeatureAnalysis(5, 3).fit(x)(torch.from_numpy(x))
    y2 = SlowFeatureAnalysis(5, 3).fit(x2)(torch.from_numpy(x2))
    # same features with the same signs: the orientation does not depend on the input basis
    torch.testing.assert_close(y1, y2, atol=1e-2, rtol=0)  # float32 inputs


def swapped_halves(x):
    """The two halves of a signal in the other order: a jump at the seam, same samples."""
    half = len(x) // 2
    return np.concatenate([x[half:], x[:half]]), half


def test_marked_episode_boundary_hides_a_jump():
    x, _ = mixed_sinusoids(t=3000, dim=4, seed=4)
    jumped, half = swapped_halves(x)
    starts = np.zeros(len(x), bool)
    starts[half] = True
    # the original signal cut at its middle has the same samples and differences
    starts_ref = np.zeros(len(x), bool)
    starts_ref[len(x) - half] = True
    ref = SlowFeatureAnalysis(4, 2).fit(x, starts_ref)
    marked = SlowFeatureAnalysis(4, 2).fit(jumped, starts)
    unmarked = SlowFeatureAnalysis(4, 2).fit(jumped)
    torch.testing.assert_close(marked.delta, ref.delta, rtol=1e-4, atol=0)
    torch.testing.assert_close(marked.weight.abs(), ref.weight.abs(), rtol=1e-3, atol=1e-4)
    assert (unmarked.delta - ref.delta).abs().max() > 0.5 * ref.delta.max()


def test_chunked_fit_equals_single_fit():
    x, _ = mixed_sinusoids(dim=5, seed=5)
    whole = SlowFeatureAnalysis(5, 3).fit(x)
    chunked = SlowFeatureAnalysis(5, 3).fit([x[:1000], x[1000:2500], x[2500:]])
    torch.testing.assert_close(whole.weight, chunked.weight, atol=1e-4, rtol=1e-4)
    # a chunk that starts an episode drops exactly the one difference across it
    starts = np.zeros(len(x), bool)
    starts[1000] = True
    marked = SlowFeatureAnalysis(5, 3).fit(x, starts)
    chunks = [(x[:1000], starts[:1000]), (x[1000:], starts[1000:])]
    torch.testing.assert_close(
        marked.delta, SlowFeatureAnalysis(5, 3).fit(chunks).delta, atol=1e-7, rtol=1e-5
    )


def test_sample_weights_downweight_differences():
    x, _ = mixed_sinusoids(t=3000, dim=4, seed=6)
    jumped, half = swapped_halves(x)
    weights = np.ones(len(x))
    weights[half] = 0.0  # the geometric mean zeroes both differences touching this frame
    weighted = SlowFeatureAnalysis(4, 2).fit(jumped, sample_weights=weights)
    starts = np.zeros(len(x), bool)
    starts[[half, half + 1]] = True
    dropped = SlowFeatureAnalysis(4, 2).fit(jumped, starts)
    torch.testing.assert_close(weighted.delta, dropped.delta, rtol=1e-4, atol=0)
    unweighted = SlowFeatureAnalysis(4, 2).fit(jumped)
    assert ((unweighted.delta - weighted.delta).abs() / weighted.delta).max() > 0.05


@pytest.mark.parametrize("weighted", [False, True])
def test_statistics_match_numpy_with_positions_pooled(weighted):
    rng = np.random.default_rng(7)
    x = rng.normal(size=(51, 3, 4)).astype(np.float32) + 5  # (T, positions, D)
    starts = np.zeros(51, bool)
    starts[[9, 24, 25, 40]] = True  # episode starts at odd and even frames, back to back
    stats = SlownessStatistics(4)
    for a, b in [(0, 20), (20, 21), (21, 51)]:  # chunks of even, single and odd length
        w = torch.ones(b - a, dtype=torch.float64) if weighted else None
        stats.update(torch.from_numpy(x[a:b]), torch.from_numpy(starts[a:b]), w)
    flat = x.reshape(-1, 4).astype(np.float64)
    np.testing.assert_allclose(stats.mean.numpy(), flat.mean(0), rtol=1e-6)
    np.testing.assert_allclose(stats.covariance.numpy(), np.cov(flat.T, bias=True), atol=1e-5)
    d = np.diff(x.astype(np.float64), axis=0)[~starts[1:]].reshape(-1, 4)  # same position
    assert stats.diff_count == len(d)
    np.testing.assert_allclose(stats.difference_covariance.numpy(), d.T @ d / len(d), atol=1e-5)
    stats.add_noise(0.5)
    np.testing.assert_allclose(
        stats.covariance.numpy(), np.cov(flat.T, bias=True) + 0.25 * np.eye(4), atol=1e-5
    )


@pytest.mark.parametrize("d", [10, 300, 601])
def test_symmetric_gram(d):
    x = torch.randn(257, d)
    torch.testing.assert_close(symmetric_gram(x, block=64), x.T @ x, rtol=1e-4, atol=1e-3)


def test_quadratic_expansion_all_monomials():
    x = torch.randn(7, 4)
    e = QuadraticExpansion(4)(x)
    assert e.shape == (7, 14) == (7, expanded_features(4, 2))
    pairs = [x[:, i] * x[:, j] for i in range(4) for j in range(i, 4)]
    torch.testing.assert_close(e, torch.cat([x, torch.stack(pairs, 1)], 1))
    assert expanded_features(32, 2) == 560
    big = torch.randn(5000, 4)  # the large-batch code paths give the same monomials
    small = QuadraticExpansion(4)(big[:7])
    torch.testing.assert_close(QuadraticExpansion(4)(big)[:7], small, rtol=0, atol=0)
    with_grad = QuadraticExpansion(4)(big.clone().requires_grad_())
    torch.testing.assert_close(with_grad[:7].detach(), small, rtol=0, atol=0)
    # the fused expand-then-linear agrees with expanding first, small and large batches
    w, b = torch.randn(3, 14), torch.randn(3)
    expansion = QuadraticExpansion(4)
    for inputs in (x, big, x[None]):
        fused = expansion.linear(inputs, w, b)
        torch.testing.assert_close(fused, QuadraticExpansion(4)(inputs) @ w.T + b)
        torch.testing.assert_close(expansion.linear(inputs, w), QuadraticExpansion(4)(inputs) @ w.T)
    # the small-batch path caches a re-laid-out weight: in-place changes must reach it
    with torch.no_grad():
        w.mul_(-2.0)
        b.add_(1.0)
    torch.testing.assert_close(expansion.linear(x, w, b), QuadraticExpansion(4)(x) @ w.T + b)
    # and gradients reach the weights through it
    wg, bg = w.clone().requires_grad_(), b.clone().requires_grad_()
    expansion.linear(x, wg, bg).sum().backward()
    torch.testing.assert_close(wg.grad, QuadraticExpansion(4)(x).sum(0).expand(3, -1))
    torch.testing.assert_close(bg.grad, torch.full((3,), 7.0))
    cubic = QuadraticExpansion(3, degree=3)(x[:, :3])
    assert cubic.shape[1] == 3 + 6 + 10
    torch.testing.assert_close(cubic[:, -1], x[:, 2] ** 3)


def test_receptive_field_patches_and_tiling():
    x = torch.arange(2 * 3 * 6 * 8, dtype=torch.float32).reshape(2, 3, 6, 8)
    p = receptive_field(x, (2, 4), (2, 4))
    assert p.shape == (2, 3 * 2, 3 * 2 * 4)
    # the second patch of row 0: rows 0-1, cols 4-7, channel-major
    torch.testing.assert_close(p[0, 1], x[0, :, 0:2, 4:8].reshape(-1))
    # channel-last order, also from a channels-last tensor: (rows, cols, channels)
    for source in (x, x.contiguous(memory_format=torch.channels_last)):
        q = receptive_field(source, (2, 4), (2, 4), channels_last=True)
        torch.testing.assert_close(q[0, 1], x[0, :, 0:2, 4:8].permute(1, 2, 0).reshape(-1))
    assert output_grid((60, 80), (10, 10), (5, 5)) == (11, 15)
    with pytest.raises(ValueError, match=r"layer 2.*\(60 - 10\) / 4 \+ 1 = 13.5"):
        output_grid((60, 80), (10, 10), (4, 4), where="layer 2")


def test_bad_input_errors():
    sfa = SlowFeatureAnalysis(3, 2)
    with pytest.raises(NotFittedError, match="not fitted"):
        sfa(torch.zeros(1, 3))
    with pytest.raises(ValueError, match=r"expected a \(T, 3\) signal"):
        sfa.fit(np.zeros((10, 4), np.float32))
    bad = np.random.default_rng(0).normal(size=(100, 3)).astype(np.float32)
    bad[17, 1] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        sfa.fit(bad)
    with pytest.raises(ValueError, match="too few samples"):
        sfa.fit(np.random.default_rng(0).normal(size=(3, 3)).astype(np.float32))
    with pytest.raises(ValueError, match="spans only 1 of its 3 directions.*ask for at most 1"):
        sfa.fit(np.repeat(np.arange(100.0, dtype=np.float32)[:, None], 3, 1))
    with pytest.raises(ValueError, match="no one-step differences"):
        sfa.fit(np.random.default_rng(0).normal(size=(20, 3)), np.ones(20, bool))
    with pytest.raises(ValueError, match="exceeds in_features"):
        SlowFeatureAnalysis(3, 4)


def test_gradient_sfa_loss():
    from torch_sfa import slowness_loss

    x, _ = mixed_sinusoids(t=2000, dim=4, seed=8)
    x = torch.from_numpy((x - x.mean(0)) / x.std(0))
    closed = SlowFeatureAnalysis(4, 2).fit(x)
    optimum = slowness_loss(closed(x)).item()
    # for white, decorrelated outputs the loss is their mean delta value
    assert optimum == pytest.approx(closed.delta.mean().item(), rel=1e-3)
    torch.manual_seed(0)
    layer = torch.nn.Linear(4, 2)
    opt = torch.optim.LBFGS(layer.parameters(), max_iter=200, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = slowness_loss(layer(x))
        loss.backward()
        return loss

    start = slowness_loss(layer(x)).item()
    opt.step(closure)
    loss = slowness_loss(layer(x)).item()
    # the loss alone trains the encoder to the closed-form slowness (which no linear map beats)
    assert start > 10 * optimum and 0.999 * optimum <= loss <= 1.05 * optimum
    with pytest.raises(ValueError, match=r"\(T, F\)"):
        slowness_loss(torch.zeros(5))


def test_paired_slowness_is_the_whitened_delta_and_trains_a_linear_encoder():
    from torch_sfa import paired_slowness, whitened_slowness

    x, _ = mixed_sinusoids(t=2000, dim=4, seed=8)
    x = torch.from_numpy((x - x.mean(0)) / x.std(0))
    closed = SlowFeatureAnalysis(4, 2).fit(x)
    y = closed(x)
    optimum = paired_slowness(y[:-1], y[1:]).item()
    assert optimum == pytest.approx(closed.delta.mean().item(), rel=1e-3)
    assert whitened_slowness(y) == pytest.approx(optimum, rel=1e-3)
    mix = torch.tensor([[2.0, 1.0], [-0.5, 3.0]])  # any invertible map of the outputs
    assert paired_slowness(y[:-1] @ mix, y[1:] @ mix).item() == pytest.approx(optimum, rel=1e-6)
    torch.manual_seed(0)
    layer = torch.nn.Linear(4, 2)
    opt = torch.optim.Adam(layer.parameters(), lr=0.05)
    for _ in range(200):
        opt.zero_grad()
        out = layer(x)
        loss = paired_slowness(out[:-1], out[1:])
        loss.backward()
        opt.step()
    assert optimum * 0.999 <= loss.item() <= 1.01 * optimum
