"""The paper's PPO: settings and the choice of features extractor."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import VecEnv

from .advantage import FlooredAdvantageBuffer
from .cnn import CustomCNN
from .extractors import FittedFeaturesExtractor, HSFAExtractor, PCAExtractor
from .feature_env import FeatureVecEnv
from .online import OnlineHSFAVecEnv, find_online
from .slowness_ppo import DEFAULT_SLOWNESS_COEF, DEFAULT_SLOWNESS_HEAD, SlownessPPO

__all__ = [
    "ADAM_KWARGS",
    "EXTRACTORS",
    "FITTED_EXTRACTORS",
    "PAPER_PPO_KWARGS",
    "MULTI_ENV_PPO_KWARGS",
    "DEFAULT_SLOWNESS_COEF",
    "DEFAULT_SLOWNESS_HEAD",
    "ROLLOUT_STEPS",
    "Rollout",
    "make_ppo",
]

# the settings the paper changed from SB3's defaults (appendix, "Agent Training")
PAPER_PPO_KWARGS: dict[str, Any] = dict(
    n_steps=128, learning_rate=2.5e-4, ent_coef=0.01, clip_range=0.1, batch_size=128
)
#: where the default rollout of several environments differs from the paper's PPO
#: (docs/reliability.md): normalised, a rollout without reward turns the value function's noise
#: into full-sized policy steps, and the policy stops exploring before it finds the goal; raw,
#: the advantages are about 0.05 in size, against which the paper's entropy bonus of 0.01
#: weighs twenty times what it does against normalised ones and slows learning
MULTI_ENV_PPO_KWARGS: dict[str, Any] = dict(normalize_advantage=False, ent_coef=0.003)
#: environment steps in every PPO update, the paper's n_steps x its one environment
ROLLOUT_STEPS = PAPER_PPO_KWARGS["n_steps"]
FITTED_EXTRACTORS: dict[str, type[FittedFeaturesExtractor]] = {
    "hsfa": HSFAExtractor,
    "pca": PCAExtractor,
}
#: hsfa-online: an hSFA fitted on the agent's own frames while it trains (agents.online);
#: naturecnn-slow: NatureCNN trained with PPO plus a slowness loss (agents.slowness_ppo)
EXTRACTORS = ("hsfa", "pca", "customcnn", "naturecnn", "hsfa-online", "naturecnn-slow")

# SB3's Adam (eps 1e-5) as one fused kernel per update instead of a dozen per parameter:
# the same algorithm, and about an eighth off PPO's update on the small MLP heads (torch >= 2.4
# on CPU; saved zips record it)
ADAM_KWARGS: dict[str, Any] = dict(eps=1e-5, fused=True)


@dataclass(frozen=True)
class Rollout:
    """How the paper's 128-step rollout of each PPO update is collected.

    The default steps 16 environments for 8 steps each, in 2 worker processes that render at
    the same time (and compute frozen features there, batched over their environments):
    every update still sees 128 fresh steps, 10 epochs of one minibatch of 128, as in the
    paper. :meth:`paper_exact` is the paper's literal setting, one environment for 128 steps.

    Attributes:
        n_envs: environments; must divide :data:`ROLLOUT_STEPS`.
        workers: processes that step the environments (0: all in the training process).
    """

    n_envs: int = 16
    workers: int = 2

    def __post_init__(self) -> None:
        if self.n_envs < 1 or ROLLOUT_STEPS % self.n_envs:
            divisors = [d for d in range(1, ROLLOUT_STEPS + 1) if ROLLOUT_STEPS % d == 0]
            raise ValueError(
                f"n_envs={self.n_envs} does not divide the rollout of {ROLLOUT_STEPS} steps; "
                f"choose one of {', '.join(map(str, divisors))}"
            )
        if self.workers < 0:
            raise ValueError(f"workers must be 0 (no worker processes) or more, got {self.workers}")

    @classmethod
    def paper_exact(cls) -> Rollout:
        """One environment, n_steps 128, in the training process: the paper's own setting."""
        return cls(n_envs=1, workers=0)

    @property
    def n_steps(self) -> int:
        """Steps per environment in each rollout."""
        return ROLLOUT_STEPS // self.n_envs

    @property
    def is_paper_exact(self) -> bool:
        return self == Rollout.paper_exact()

    @property
    def ppo_kwargs(self) -> dict[str, Any]:
        """PPO settings that depend on the rollout: see :meth:`ppo_defaults`."""
        return self.ppo_defaults(self.n_envs)

    @staticmethod
    def ppo_defaults(n_envs: int) -> dict[str, Any]:
        """PPO settings that depend on the rollout of ``n_envs`` environments: with one the
        paper's (SB3's per-minibatch advantage normalisation, entropy coefficient 0.01), with
        several :data:`MULTI_ENV_PPO_KWARGS`."""
        if n_envs == 1:
            return {"normalize_advantage": True, "ent_coef": PAPER_PPO_KWARGS["ent_coef"]}
        return dict(MULTI_ENV_PPO_KWARGS)

    def training_threads(self, precomputed_features: bool) -> int | None:
        """torch threads for the training process: 1 beside workers that compute the
        features, whose update is a small MLP's (2 threads only contend with the workers);
        None (torch's default) otherwise, e.g. for a CNN trained in the policy."""
        return 1 if self.workers and precomputed_features else None

    def describe(self) -> str:
        """E.g. "16 envs x 8 steps, 2 workers" or "paper-exact: 1 env x 128 steps"."""
        if self.is_paper_exact:
            return f"paper-exact: 1 env x {self.n_steps} steps"
        workers = f", {self.workers} workers" if self.workers else ""
        return f"{self.n_envs} envs x {self.n_steps} steps{workers}"


def make_ppo(
    env: VecEnv,
    extractor: str,
    model: torch.nn.Module | str | os.PathLike | None = None,
    *,
    precompute_features: bool = False,
    trainable: bool = False,
    feature_scale: float = 1.0,
    advantage_floor: float | None = None,
    zero_value_head: bool = False,
    device: torch.device | str = "auto",
    online: dict[str, Any] | None = None,
    slowness_coef: float = DEFAULT_SLOWNESS_COEF,
    slowness_head: int = DEFAULT_SLOWNESS_HEAD,
    **ppo_kwargs: Any,
) -> PPO:
    """PPO with the paper's settings and one of :data:`EXTRACTORS`.

    With several environments the advantages are not normalised per minibatch and the entropy
    coefficient is 0.003 (the paper, with one: SB3's normalisation and 0.01):
    :meth:`Rollout.ppo_defaults`. Pass ``normalize_advantage`` or ``ent_coef`` to choose.

    Args:
        env: image-observation VecEnv. With ``precompute_features`` it may also give the
            features already (a :class:`WorkerVecEnv` whose workers wrap a FeatureVecEnv).
        extractor: "hsfa", "pca" (fitted, frozen), "customcnn" or "naturecnn" (trained),
            "hsfa-online" (an hSFA fitted on the agent's own frames as it trains: ``env`` is
            wrapped in an :class:`OnlineHSFAVecEnv`, the policy is an MlpPolicy on its
            features; pass :class:`OnlineHSFALogger` to ``learn`` for its TensorBoard
            curves) or "naturecnn-slow" (:class:`SlownessPPO`: NatureCNN trained with PPO
            plus ``slowness_coef`` x the slowness of its features).
        model: the fitted model (module or path) for "hsfa" and "pca".
        precompute_features: for "hsfa" and "pca": compute the features once per step in a
            :class:`FeatureVecEnv` and train an MlpPolicy on them (the fast path); the model
            is then not part of the saved PPO zip.
        trainable: for "hsfa": train the hSFA with the policy.
        feature_scale: for "hsfa" and "pca": the fitted features are multiplied by it before
            the policy's MLP (see :class:`FittedFeaturesExtractor`).
        advantage_floor: normalise each rollout's advantages by max(std, floor) in a
            :class:`FlooredAdvantageBuffer` instead of SB3's per-minibatch normalisation;
            None: SB3's.
        zero_value_head: start the value head's last layer at zero: before the first reward
            every value target is then 0, the value stays 0 and the advantages are exactly
            0, so the policy moves only by its entropy bonus, towards uniform actions.
        device: torch device for the policy (and the features).
        online: for "hsfa-online": arguments of :class:`OnlineHSFAVecEnv` (``refit_at``,
            ``window``, ``align``, ...).
        slowness_coef: for "naturecnn-slow": the auxiliary loss's weight.
        slowness_head: for "naturecnn-slow": outputs of the linear head the loss is taken on
            (0: on NatureCNN's 512 features).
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
    if feature_scale != 1.0 and fitted is None:
        raise ValueError("feature_scale is for the fitted extractors (hsfa, pca)")
    if advantage_floor is not None:
        if extractor == "naturecnn-slow":
            raise ValueError("naturecnn-slow keeps its own rollout buffer: no advantage_floor")
        if ppo_kwargs.get("normalize_advantage") is False:
            raise ValueError("advantage_floor is a normalisation: not with normalize_advantage")
        ppo_kwargs.update(
            normalize_advantage=False,
            rollout_buffer_class=FlooredAdvantageBuffer,
            rollout_buffer_kwargs=dict(advantage_floor=advantage_floor),
        )

    # n_envs x n_steps = the paper's 128 steps per update, unless n_steps is given
    if online is not None and extractor != "hsfa-online":
        raise ValueError("online= is for the hsfa-online extractor")
    n_steps = ppo_kwargs.pop("n_steps", None) or Rollout(env.num_envs, workers=0).n_steps
    ppo_kwargs = {**Rollout.ppo_defaults(env.num_envs), **ppo_kwargs}
    model = str(model) if isinstance(model, os.PathLike) else model
    policy_kwargs: dict[str, Any] = dict(optimizer_kwargs=dict(ADAM_KWARGS))
    algorithm: Callable[..., PPO] = PPO
    if extractor == "hsfa-online":
        if find_online(env) is None:
            env = OnlineHSFAVecEnv(env, **{"device": get_device(device), **(online or {})})
        elif online is not None:
            raise ValueError(
                "env already holds an OnlineHSFAVecEnv: configure it there, not by online="
            )
        policy = "MlpPolicy"
    elif extractor == "naturecnn-slow":
        policy = "CnnPolicy"
        algorithm = partial(SlownessPPO, slowness_coef=slowness_coef, slowness_head=slowness_head)
    elif precompute_features:
        if len(env.observation_space.shape) > 1:  # images: compute the features here
            env = FeatureVecEnv(env, fitted, device=device, model=model, scale=feature_scale)
        policy = "MlpPolicy"
    else:
        policy = "CnnPolicy"
        if extractor == "customcnn":
            policy_kwargs["features_extractor_class"] = CustomCNN
        elif fitted is not None:
            kwargs: dict[str, Any] = dict(model=model)
            if trainable:
                kwargs["trainable"] = True
            if feature_scale != 1.0:
                kwargs["scale"] = feature_scale
            policy_kwargs.update(features_extractor_class=fitted, features_extractor_kwargs=kwargs)
    agent = algorithm(
        policy,
        env,
        policy_kwargs=policy_kwargs,
        device=device,
        **{**PAPER_PPO_KWARGS, "n_steps": n_steps, **ppo_kwargs},
    )
    if zero_value_head:
        with torch.no_grad():
            agent.policy.value_net.weight.zero_()
            agent.policy.value_net.bias.zero_()
    return agent
