"""The paper's PPO: settings and the choice of features extractor."""

from __future__ import annotations

import os
from dataclasses import dataclass, fields
from typing import Any

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

from .advantage import FlooredAdvantageBuffer
from .algorithms import DEFAULT_ALGORITHM, Algorithm, algorithm_named
from .recipes import RECIPES, Recipe

__all__ = [
    "ADAM_KWARGS",
    "PAPER_PPO_KWARGS",
    "MULTI_ENV_PPO_KWARGS",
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
        workers: processes that step the environments (0: all in the training process);
            at most one per environment, so more than ``n_envs`` become ``n_envs``.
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
        object.__setattr__(self, "workers", min(self.workers, self.n_envs))  # one env each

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
    extractor: str | Recipe,
    model: torch.nn.Module | str | os.PathLike | None = None,
    *,
    algorithm: str | Algorithm = DEFAULT_ALGORITHM,
    advantage_floor: float | None = None,
    zero_value_head: bool = False,
    device: torch.device | str = "auto",
    **kwargs: Any,
) -> PPO:
    """PPO (or another algorithm of :data:`agents.ALGORITHMS`) with the paper's settings and
    a features extractor of :data:`RECIPES`.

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
            plus ``slowness_coef`` x the slowness of its features); see :mod:`agents.recipes`.
        model: the fitted model (module or path) for "hsfa" and "pca".
        algorithm: "ppo" (SB3's PPO, or the kind's own: SlownessPPO) or "recurrent-ppo"
            (sb3-contrib's RecurrentPPO: an LSTM of 256 units, sb3-contrib's default, between
            the features and the heads, with the same settings as PPO); see
            :mod:`agents.algorithms`.
        advantage_floor: normalise each rollout's advantages by max(std, floor) in a
            :class:`FlooredAdvantageBuffer` instead of SB3's per-minibatch normalisation;
            None: SB3's.
        zero_value_head: start the value head's last layer at zero: before the first reward
            every value target is then 0, the value stays 0 and the advantages are exactly
            0, so the policy moves only by its entropy bonus, towards uniform actions.
        device: torch device for the policy (and the features).
        **kwargs: the extractor's options (its :class:`Options` fields: e.g.
            ``precompute_features``, ``trainable`` and ``feature_scale`` for "hsfa";
            ``refit_at``, ``window`` and ``align`` for "hsfa-online"; ``slowness_coef`` and
            ``slowness_head`` for "naturecnn-slow"), then PPO settings that override the
            paper's (e.g. ``seed``, ``verbose``, ``n_epochs``).
    """
    recipe = _recipe(extractor)
    own = {f.name: f for f in fields(recipe.options_class)}
    defaults = {f.name: f.default for r in RECIPES.values() for f in fields(r.options_class)}
    values = {k: kwargs.pop(k) for k in list(kwargs) if k in own or k in defaults}
    # another kind's option at its default changes nothing (precompute_features=False)
    values = {k: v for k, v in values.items() if k in own or v != defaults[k]}
    if model is not None:
        values["model"] = str(model) if isinstance(model, os.PathLike) else model
    options = recipe.options(**values)
    algorithm = algorithm if isinstance(algorithm, Algorithm) else algorithm_named(algorithm)
    algorithm.check(advantage_floor=advantage_floor)
    ppo_kwargs = _ppo_settings(env, advantage_floor, kwargs)
    policy_kwargs: dict[str, Any] = dict(optimizer_kwargs=dict(ADAM_KWARGS))
    agent = recipe.build(env, options, policy_kwargs, algorithm, device=device, **ppo_kwargs)
    if zero_value_head:
        with torch.no_grad():
            agent.policy.value_net.weight.zero_()
            agent.policy.value_net.bias.zero_()
    return agent


def _recipe(extractor: str | Recipe) -> Recipe:
    if isinstance(extractor, Recipe):
        return extractor
    if extractor not in RECIPES:
        raise ValueError(f"unknown extractor {extractor!r}; choose one of {', '.join(RECIPES)}")
    return RECIPES[extractor]


def _ppo_settings(
    env: VecEnv, advantage_floor: float | None, ppo_kwargs: dict[str, Any]
) -> dict[str, Any]:
    """The paper's PPO settings with the rollout's defaults (n_envs x n_steps = the paper's
    128 steps per update, unless n_steps is given) and ``ppo_kwargs`` over them."""
    if advantage_floor is not None:
        if ppo_kwargs.get("normalize_advantage") is False:
            raise ValueError("advantage_floor is a normalisation: not with normalize_advantage")
        ppo_kwargs.update(
            normalize_advantage=False,
            rollout_buffer_class=FlooredAdvantageBuffer,
            rollout_buffer_kwargs=dict(advantage_floor=advantage_floor),
        )
    n_steps = ppo_kwargs.pop("n_steps", None) or Rollout(env.num_envs, workers=0).n_steps
    return {
        **PAPER_PPO_KWARGS,
        **Rollout.ppo_defaults(env.num_envs),
        "n_steps": n_steps,
        **ppo_kwargs,
    }
