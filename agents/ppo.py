"""The paper's PPO: settings and the choice of features extractor."""

from __future__ import annotations

import os
from typing import Any

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

from .cnn import CustomCNN
from .extractors import FittedFeaturesExtractor, HSFAExtractor, PCAExtractor
from .feature_env import FeatureVecEnv

__all__ = ["ADAM_KWARGS", "EXTRACTORS", "FITTED_EXTRACTORS", "PAPER_PPO_KWARGS", "make_ppo"]

# the settings the paper changed from SB3's defaults (appendix, "Agent Training")
PAPER_PPO_KWARGS: dict[str, Any] = dict(
    n_steps=128, learning_rate=2.5e-4, ent_coef=0.01, clip_range=0.1, batch_size=128
)
FITTED_EXTRACTORS: dict[str, type[FittedFeaturesExtractor]] = {
    "hsfa": HSFAExtractor,
    "pca": PCAExtractor,
}
EXTRACTORS = ("hsfa", "pca", "customcnn", "naturecnn")
# SB3's Adam (eps 1e-5) as one fused kernel per update instead of a dozen per parameter:
# the same algorithm, and about an eighth off PPO's update on the small MLP heads (torch >= 2.4
# on CPU; saved zips record it)
ADAM_KWARGS: dict[str, Any] = dict(eps=1e-5, fused=True)


def make_ppo(
    env: VecEnv,
    extractor: str,
    model: torch.nn.Module | str | os.PathLike | None = None,
    *,
    precompute_features: bool = False,
    trainable: bool = False,
    device: torch.device | str = "auto",
    **ppo_kwargs: Any,
) -> PPO:
    """PPO with the paper's settings and one of :data:`EXTRACTORS`.

    Args:
        env: image-observation VecEnv.
        extractor: "hsfa", "pca" (fitted, frozen), "customcnn" or "naturecnn" (trained).
        model: the fitted model (module or path) for "hsfa" and "pca".
        precompute_features: for "hsfa" and "pca": compute the features once per step in a
            :class:`FeatureVecEnv` and train an MlpPolicy on them (the fast path); the model
            is then not part of the saved PPO zip.
        trainable: for "hsfa": train the hSFA with the policy.
        device: torch device for the policy (and the features).
        **ppo_kwargs: override PPO settings (e.g. ``seed``, ``verbose``, ``n_epochs``).
    """
    if extractor not in EXTRACTORS:
        raise ValueError(f"unknown extractor {extractor!r}; choose one of {', '.join(EXTRACTORS)}")
    fitted = FITTED_EXTRACTORS.get(extractor)
    if fitted is not None and model is None:
        raise ValueError(f"the {extractor} extractor needs a fitted model: pass model=")
    if fitted is None and model is not None:
        raise ValueError(f"the {extractor} extractor is trained end to end and takes no model")
    if trainable and extractor != "hsfa":
        raise ValueError("only the hsfa extractor can be made trainable")
    if precompute_features and (fitted is None or trainable):
        raise ValueError("precomputed features need a frozen fitted extractor (hsfa or pca)")

    model = str(model) if isinstance(model, os.PathLike) else model
    policy_kwargs: dict[str, Any] = dict(optimizer_kwargs=dict(ADAM_KWARGS))
    if precompute_features:
        env, policy = FeatureVecEnv(env, fitted, device=device, model=model), "MlpPolicy"
    else:
        policy = "CnnPolicy"
        if extractor == "customcnn":
            policy_kwargs["features_extractor_class"] = CustomCNN
        elif fitted is not None:
            kwargs: dict[str, Any] = dict(model=model)
            if trainable:
                kwargs["trainable"] = True
            policy_kwargs.update(features_extractor_class=fitted, features_extractor_kwargs=kwargs)
    return PPO(
        policy,
        env,
        policy_kwargs=policy_kwargs,
        device=device,
        **{**PAPER_PPO_KWARGS, **ppo_kwargs},
    )
