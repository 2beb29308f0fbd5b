"""Features of the frames of a data file: from a fitted hSFA or PCA, or a trained agent's CNN.

model = fitted_model("hsfa", Path("models/starmaze_hsfa.pt"))
features = compute_features(model, walk.observations)          # (T, 32) float64
extract, info = agent_features_extractor(Path("runs/StarMazeArm_naturecnn_s0"))
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor
from tqdm.auto import tqdm

from torch_sfa import PAPER_FEATURES, PrincipalComponents

__all__ = [
    "N_COMPONENTS",
    "Extract",
    "agent_features_extractor",
    "compute_features",
    "fitted_model",
    "reduce_by_pca",
]

N_COMPONENTS = PAPER_FEATURES  # features analysed; a trained CNN's outputs are reduced to this many

Extract = Callable[[Tensor], Tensor]  # (N, C, H, W) uint8 -> (N, F)


@torch.no_grad()
def compute_features(
    extract: Extract,
    observations: np.ndarray,
    batch_size: int = 512,
    device: torch.device | str = "cpu",
    desc: str = "features",
) -> np.ndarray:
    """Apply ``extract`` to (T, H, W, C) uint8 frames in batches; returns (T, F) float64."""
    out = []
    for start in tqdm(range(0, len(observations), batch_size), desc=desc, unit="batch"):
        batch = torch.from_numpy(observations[start : start + batch_size]).to(device)
        out.append(extract(batch.permute(0, 3, 1, 2)).double().cpu())
    return torch.cat(out).numpy()


def fitted_model(extractor: str, path: Path) -> torch.nn.Module:
    """The fitted hSFA or image PCA saved at ``path``."""
    from experiments.registry import recipe

    if path.is_dir():
        raise FileNotFoundError(
            f"--model {path} is a folder: for {extractor}, name the fitted .pt file "
            f"(experiments.fit_{extractor} --out, or a run's feature_model.pt)"
        )
    if not path.is_file():
        raise FileNotFoundError(
            f"no {extractor} model at {path}: fit one with "
            f"python -m experiments.fit_{extractor} --data TRAIN.npz --out {path}"
        )
    return recipe(extractor).extractor_class.model_class.load(path).eval()


def agent_features_extractor(target: Path, device: str = "cpu") -> tuple[Extract, dict[str, Any]]:
    """The features extractor of a trained PPO agent, as a function of uint8 (N, C, H, W).

    Args:
        target: a run directory of ``experiments.train`` (its final model, else its
            checkpoint) or an SB3 PPO zip.

    Returns:
        ``(extract, info)``: the extractor applied after SB3's own preprocessing, and
        ``{"model": zip path, "env": the run's env id or None, "extractor_class": its class,
        "agent_steps": environment steps the agent was trained for}``.
    """
    from experiments.runs.files import load_run_agent, resolve_agent

    zip_path, run = resolve_agent(target)
    settings = run.read_settings() if run.settings.is_file() else {}
    if settings.get("precompute_features"):
        raise ValueError(
            f"{target} was trained on precomputed {settings.get('extractor')} features; its "
            "policy has no image features extractor. Analyse the fitted model instead: "
            f"--extractor {settings.get('extractor')} --model {settings.get('model')}"
        )
    agent = load_run_agent(zip_path, settings, device=device)
    policy = agent.policy.eval()
    extractor = policy.features_extractor

    def extract(x: Tensor) -> Tensor:
        return policy.extract_features(x, extractor)

    return extract, {
        "model": str(zip_path),
        "env": settings.get("env"),
        "extractor_class": type(extractor).__name__,
        "agent_steps": int(agent.num_timesteps),
    }


def reduce_by_pca(
    raw: np.ndarray, fit_rows: int, n_components: int = N_COMPONENTS
) -> tuple[np.ndarray, np.ndarray]:
    """Whitened principal components of ``raw`` (T, D), fitted on its first ``fit_rows`` rows.

    Returns ``(components (T, n_components), explained_variance_ratio (n_components,))``;
    ``n_components`` is capped at D.
    """
    k = min(n_components, raw.shape[1])
    pca = PrincipalComponents(raw.shape[1], k, whiten=True)
    x = torch.as_tensor(raw, dtype=torch.float32)
    pca.fit(x[:fit_rows])
    with torch.no_grad():
        reduced = pca(x).double().numpy()
    return reduced, pca.explained_variance_ratio.double().numpy()
