"""Principal components in closed form, exact and randomized."""

import numpy as np
import pytest
import torch

from torch_sfa import NotFittedError, PrincipalComponents


def low_rank_data(n=3000, d=50, rank=6, seed=0):
    rng = np.random.default_rng(seed)
    scales = np.linspace(10, 3, rank)
    latent = rng.normal(size=(n, rank)) * scales
    basis = np.linalg.qr(rng.normal(size=(d, rank)))[0]
    return (latent @ basis.T + 0.05 * rng.normal(size=(n, d)) + 4).astype(np.float32)


@pytest.mark.parametrize("exact_max_dim", [4096, 10])  # exact eigh, randomized iteration
def test_matches_numpy_svd(exact_max_dim):
    x = low_rank_data()
    pca = PrincipalComponents(50, 4, exact_max_dim=exact_max_dim).fit(x)
    xc = x.astype(np.float64) - x.mean(0)
    _, s, vt = np.linalg.svd(xc, full_matrices=False)
    np.testing.assert_allclose(pca.explained_variance.numpy(), s[:4] ** 2 / len(x), rtol=1e-3)
    overlap = np.abs(pca.components.double().numpy() @ vt[:4].T)
    np.testing.assert_allclose(np.diag(overlap), 1, atol=1e-4)
    total = (xc**2).sum() / len(x)
    np.testing.assert_allclose(
        pca.explained_variance_ratio.numpy(), s[:4] ** 2 / len(x) / total, rtol=1e-3
    )
    y = pca(torch.from_numpy(x)).double()
    torch.testing.assert_close(
        torch.cov(y.T, correction=0), torch.eye(4).double(), atol=1e-3, rtol=0
    )


def test_errors_and_state_dict():
    pca = PrincipalComponents(5, 2)
    with pytest.raises(NotFittedError):
        pca(torch.zeros(1, 5))
    with pytest.raises(ValueError, match=r"expected \(N, 5\)"):
        pca.fit(np.zeros((10, 4)))
    x = low_rank_data(d=5, rank=2)
    pca.fit(x)
    clone = PrincipalComponents(5, 2)
    clone.load_state_dict(pca.state_dict())
    torch.testing.assert_close(clone(torch.from_numpy(x)), pca(torch.from_numpy(x)))


def test_the_fit_command_writes_a_model_that_loads(tmp_path, capsys):
    """python -m experiments.fit_pca end to end (the study's fit/*/pca step, which the
    two-node cluster test no longer runs)."""
    from agents import ImagePCA
    from experiments import fit_pca

    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (60, 60, 80, 3), np.uint8)
    data, out = tmp_path / "walk.npz", tmp_path / "models" / "pca.pt"
    np.savez(data, observations=frames, episode_starts=np.eye(1, 60, dtype=bool)[0],
             positions=np.zeros((60, 2)), headings=np.zeros(60))  # fmt: skip
    fit_pca.main(["--data", str(data), "--components", "4", "--out", str(out)])
    assert f"saved {out}" in capsys.readouterr().out
    model = ImagePCA.load(out)
    assert model.out_features == 4
    x = torch.from_numpy(frames[:5]).permute(0, 3, 1, 2)
    assert model(x).shape == (5, 4) and torch.isfinite(model(x)).all()
