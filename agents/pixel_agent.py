"""One self-contained agent from a policy trained on precomputed features.

The fast path (:class:`agents.FeatureVecEnv`) trains an MlpPolicy on the features of a frozen
fitted model; that zip needs the model file and a FeatureVecEnv to act. :func:`pixel_agent`
rebuilds the same agent as a CnnPolicy whose features extractor carries the fitted model
(frozen, as :class:`HSFAExtractor` keeps it) and whose MLP, action and value heads are the
trained ones, so ``PPO.load(path)`` acts on the environment's raw pixels and nothing else.
A RecurrentPPO feature agent (an MlpLstmPolicy) becomes a RecurrentPPO with a CnnLstmPolicy,
its LSTMs the trained ones.
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from .algorithms import algorithm_of
from .extractors import FittedFeaturesExtractor, HSFAExtractor

__all__ = ["pixel_agent"]

_EXTRACTOR_PREFIXES = ("features_extractor.", "pi_features_extractor.", "vf_features_extractor.")


class _Spaces(gym.Env):
    """An environment that only declares its spaces: what PPO needs to build a policy."""

    def __init__(self, observation_space: gym.Space, action_space: gym.Space) -> None:
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple:
        raise RuntimeError("a spaces-only stand-in has no observations")

    def step(self, action: Any) -> tuple:
        raise RuntimeError("a spaces-only stand-in has no observations")


def pixel_agent(
    feature_agent: PPO,
    observation_space: gym.spaces.Box,
    model: torch.nn.Module | str | os.PathLike,
    extractor_class: type[FittedFeaturesExtractor] = HSFAExtractor,
    scale: float = 1.0,
) -> PPO:
    """The CnnPolicy agent that acts on pixels as ``feature_agent`` acts on their features.

    Args:
        feature_agent: PPO with an MlpPolicy trained on ``extractor_class`` features of
            ``model`` (e.g. on a FeatureVecEnv), or RecurrentPPO with an MlpLstmPolicy (the
            agent is then of its class, with its CnnLstmPolicy).
        observation_space: the environment's image observations, e.g. Box(0, 255, (60, 80, 3),
            uint8); SB3 transposes channel-last images as it does for any CnnPolicy.
        model: the fitted model the features came from (module or file).
        extractor_class: :class:`HSFAExtractor` or :class:`PCAExtractor`.
        scale: the factor the training features were multiplied by (the extractor's).

    Returns:
        A PPO whose policy holds the extractor (frozen) and the trained heads, with the
        feature agent's step count, optimizer state and settings; ``save`` it and
        ``PPO.load`` acts on raw observations.
    """
    policy_kwargs = dict(feature_agent.policy_kwargs)
    policy_kwargs.update(features_extractor_class=extractor_class)
    model = str(model) if isinstance(model, os.PathLike) else model
    policy_kwargs["features_extractor_kwargs"] = dict(model=model)
    if scale != 1.0:
        policy_kwargs["features_extractor_kwargs"]["scale"] = scale
    env = DummyVecEnv([lambda: _Spaces(observation_space, feature_agent.action_space)])
    agent = type(feature_agent)(
        algorithm_of(feature_agent).policy("CnnPolicy"),
        env,
        learning_rate=feature_agent.learning_rate,
        n_steps=feature_agent.n_steps * feature_agent.n_envs,  # the same rollout, one env
        batch_size=feature_agent.batch_size,
        n_epochs=feature_agent.n_epochs,
        gamma=feature_agent.gamma,
        gae_lambda=feature_agent.gae_lambda,
        clip_range=feature_agent.clip_range,
        ent_coef=feature_agent.ent_coef,
        normalize_advantage=feature_agent.normalize_advantage,
        vf_coef=feature_agent.vf_coef,
        max_grad_norm=feature_agent.max_grad_norm,
        policy_kwargs=policy_kwargs,
        device=feature_agent.device,
        seed=feature_agent.seed,
    )
    extractor = agent.policy.features_extractor
    if extractor.features_dim != feature_agent.observation_space.shape[0]:
        raise ValueError(
            f"the agent was trained on {feature_agent.observation_space.shape[0]} features, but "
            f"the {extractor.model_name} model gives {extractor.features_dim}: pass the model "
            "the training features came from"
        )
    heads = {
        k: v
        for k, v in feature_agent.policy.state_dict().items()
        if not k.startswith(_EXTRACTOR_PREFIXES)
    }
    missing, unexpected = agent.policy.load_state_dict(heads, strict=False)
    if unexpected or any(not k.startswith(_EXTRACTOR_PREFIXES) for k in missing):
        raise ValueError(
            f"the two policies differ beyond their features extractors (missing {missing}, "
            f"unexpected {unexpected}): was the feature agent built with other net_arch?"
        )
    # the frozen extractor has no parameters, so both optimizers see the same parameter list
    agent.policy.optimizer.load_state_dict(feature_agent.policy.optimizer.state_dict())
    agent.num_timesteps = feature_agent.num_timesteps
    agent._n_updates = feature_agent._n_updates
    agent.ep_info_buffer = feature_agent.ep_info_buffer
    agent.ep_success_buffer = feature_agent.ep_success_buffer
    return agent
