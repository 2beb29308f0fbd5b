"""The fast path for frozen fitted features: compute them once per environment step.

SB3's PPO recomputes a policy's features for every minibatch of every epoch (10 by
default). For a frozen extractor those are the same numbers each time, so
:class:`FeatureVecEnv` computes them once, when the observation arrives, and the policy is a
plain MlpPolicy on the feature vectors.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from .extractors import FittedFeaturesExtractor, HSFAExtractor

__all__ = ["FeatureVecEnv"]


class FeatureVecEnv(VecEnvWrapper):
    """Replaces image observations by the features of a frozen fitted extractor.

    The features equal those the extractor gives inside a policy (same pixels, same model);
    the terminal observations SB3 bootstraps from are converted too.

    Args:
        venv: a VecEnv with image observations (raw uint8 pixels, either layout).
        extractor_class: a :class:`FittedFeaturesExtractor` such as HSFAExtractor.
        device: where the model runs ("auto": CUDA when available).
        **extractor_kwargs: for the extractor, e.g. ``model="models/starmaze_hsfa.pt"``.

    Observations: (n_envs, features_dim) float32.

    Example::

        env = FeatureVecEnv(make_vec_env(...), HSFAExtractor, model="models/starmaze_hsfa.pt")
        PPO("MlpPolicy", env)
    """

    def __init__(
        self,
        venv: VecEnv,
        extractor_class: type[FittedFeaturesExtractor] = HSFAExtractor,
        device: torch.device | str = "auto",
        **extractor_kwargs: Any,
    ) -> None:
        if extractor_kwargs.get("trainable"):
            raise ValueError(
                "precomputed features are frozen: a trainable extractor belongs in the policy"
            )
        # the VecEnv delivers raw pixels, which is what SB3 calls normalized_image=True
        extractor = extractor_class(
            venv.observation_space, normalized_image=True, **extractor_kwargs
        )
        if extractor.model is None:
            raise FileNotFoundError(
                f"no {extractor.model_name} model file at {extractor.model_path}"
            )
        self.device = get_device(device)
        self.extractor = extractor.to(self.device).eval()
        space = spaces.Box(-np.inf, np.inf, (extractor.features_dim,), np.float32)
        super().__init__(venv, observation_space=space)

    def features(self, obs: np.ndarray) -> np.ndarray:
        """(n, *image shape) raw observations -> (n, features_dim) float32 features."""
        return self.extractor(torch.as_tensor(obs, device=self.device)).cpu().numpy()

    def reset(self) -> VecEnvObs:
        return self.features(self.venv.reset())

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        for info in infos:
            if "terminal_observation" in info:
                info["terminal_observation"] = self.features(info["terminal_observation"][None])[0]
        return self.features(obs), rewards, dones, infos
