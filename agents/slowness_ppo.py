"""PPO whose trainable encoder also learns slow features: an auxiliary slowness loss.

Every gradient step minimises PPO's loss plus ``slowness_coef`` times
:func:`torch_sfa.slowness_loss` of the encoder's features of that minibatch, taken in the
rollout's time order, with no difference between two environments or across an episode start.

    model = SlownessPPO("CnnPolicy", env, slowness_coef=0.01)   # NatureCNN + slowness

SB3's PPO draws each minibatch from the rollout in shuffled order. :class:`IndexedRolloutBuffer`
remembers which samples it drew; the policy puts their features back in time order and adds
the auxiliary loss to the objective SB3 backpropagates, through the value output (see
:func:`add_to_objective`), so SB3's update (clipping included) sees the sum.

SB3's public API does not say which samples a minibatch holds, so this hooks its internals
(``RolloutBuffer._get_samples``, ``ActorCriticPolicy._build``) rather than copy ``PPO.train``;
pyproject.toml pins SB3 to the tested minor versions, and ``tests/test_online.py`` names any of
those internals that changed.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.policies import ActorCriticCnnPolicy
from torch import Tensor, nn

from torch_sfa import PAPER_FEATURES, slowness_loss

__all__ = [
    "DEFAULT_SLOWNESS_COEF",
    "DEFAULT_SLOWNESS_HEAD",
    "IndexedRolloutBuffer",
    "SlownessCnnPolicy",
    "SlownessPPO",
    "add_to_objective",
    "time_order",
]


#: the auxiliary loss's weight: at 0.01 it is of the order of PPO's own loss terms on
#: StarMazeArm (slowness loss 1.3 to 5 over the first updates, PPO's loss about 0.015)
DEFAULT_SLOWNESS_COEF = 0.01
#: outputs of the linear head the loss is taken on: as many as the hSFA's features
DEFAULT_SLOWNESS_HEAD = PAPER_FEATURES


class IndexedRolloutBuffer(RolloutBuffer):
    """SB3's rollout buffer that remembers the samples of the last minibatch it gave out.

    ``last_indices`` are positions in :meth:`get`'s flattened order, environment-major:
    position ``env * buffer_size + step``.
    """

    last_indices: np.ndarray | None = None

    def _get_samples(self, batch_inds: np.ndarray, env: Any = None) -> Any:
        self.last_indices = batch_inds
        return super()._get_samples(batch_inds, env)


def time_order(indices: np.ndarray, buffer_size: int, episode_starts: np.ndarray) -> tuple:
    """The order that sorts a minibatch in time, and where its time-ordered run breaks.

    Args:
        indices: (B,) minibatch positions ``env * buffer_size + step``.
        buffer_size: steps per environment in the rollout.
        episode_starts: (buffer_size, n_envs) bool, True where a step begins an episode.

    Returns:
        ``(order, starts)``: (B,) permutation into time order, and (B,) bool, True where the
        sorted sample does not directly follow the previous one in one episode.
    """
    order = np.argsort(indices, kind="stable")
    positions = indices[order]
    env, step = np.divmod(positions, buffer_size)
    starts = episode_starts[step, env].astype(bool) | (step == 0)
    starts[1:] |= np.diff(positions) != 1
    starts[0] = True
    return order, starts


class _AddToObjective(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: Tensor, loss: Tensor) -> Tensor:
        return x.clone()

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, Tensor]:
        return grad, torch.ones((), dtype=grad.dtype, device=grad.device)


def add_to_objective(x: Tensor, loss: Tensor) -> Tensor:
    """``x`` unchanged, but a backward pass through it also backpropagates ``loss``.

    Whatever objective is differentiated through the result gains ``+ loss``: its gradient
    is added once, however ``x`` is used downstream.
    """
    return _AddToObjective.apply(x, loss)


class SlownessCnnPolicy(ActorCriticCnnPolicy):
    """SB3's CnnPolicy (NatureCNN unless told otherwise) with the auxiliary slowness loss.

    Args:
        slowness_head: outputs of a linear head on the encoder's features that the loss is
            taken on (0: on the features themselves). Decorrelating F features needs more
            than F samples; with NatureCNN's 512 features and a 128-step minibatch the loss
            is lowest when most features are dead (constant), which a head of fewer outputs
            avoids: the encoder then only has to span as many slow directions.
        *args, **kwargs: as for SB3's ``ActorCriticCnnPolicy``.

    While :class:`SlownessPPO` trains, ``rollout`` is its buffer and ``slowness_coef`` its
    coefficient; acting and loading need neither.
    """

    rollout: IndexedRolloutBuffer | None = None
    slowness_coef: float = 0.0

    def __init__(self, *args: Any, slowness_head: int = 0, **kwargs: Any) -> None:
        if isinstance(slowness_head, bool) or not isinstance(slowness_head, int):
            raise TypeError(f"slowness_head must be a whole number, got {slowness_head!r}")
        if slowness_head < 0:
            raise ValueError(f"slowness_head must be >= 0 (0: no head), got {slowness_head}")
        self.slowness_head_size = slowness_head  # read by _build, which __init__ calls
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule: Any) -> None:
        # before the optimiser is made (at the end of _build), so that it trains the head too
        head = self.slowness_head_size
        self.slowness_head = nn.Linear(self.features_dim, head) if head else None
        super()._build(lr_schedule)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "slowness_head": self.slowness_head_size}

    def extract_features(self, obs: Tensor, features_extractor: Any = None) -> Any:
        features = super().extract_features(obs, features_extractor)
        self._features = features
        return features

    def evaluate_actions(self, obs: Tensor, actions: Tensor) -> tuple:
        values, log_prob, entropy = super().evaluate_actions(obs, actions)
        rollout = self.rollout
        if self.slowness_coef and rollout is not None and rollout.last_indices is not None:
            features, self._features = self._features, None  # no graph kept past the update
            if isinstance(features, tuple):  # separate actor and critic extractors: the actor's
                features = features[0]
            order, starts = time_order(
                rollout.last_indices, rollout.buffer_size, rollout.episode_starts
            )
            if not starts[1:].all():  # at least one one-step difference
                y = features[torch.as_tensor(order)]
                if self.slowness_head is not None:
                    y = self.slowness_head(y)
                loss = slowness_loss(y, torch.as_tensor(starts))
                self.slowness_losses.append(loss.detach())
                values = add_to_objective(values, self.slowness_coef * loss)
        return values, log_prob, entropy


class SlownessPPO(PPO):
    """PPO (SB3's, unchanged) plus ``slowness_coef`` x the slowness of the encoder's features.

    Args:
        policy: a :class:`SlownessCnnPolicy` or "CnnPolicy" (taken to mean it).
        slowness_coef: weight of :func:`torch_sfa.slowness_loss`; 0 is plain PPO.
        slowness_head: outputs of the linear head the loss is taken on (0: on the encoder's
            features; see :class:`SlownessCnnPolicy`); ``policy_kwargs`` may set it too.
        **kwargs: as for :class:`stable_baselines3.PPO`.

    TensorBoard: ``train/slowness_loss``, the mean auxiliary loss (before the coefficient) of
    each update's minibatches.
    """

    def __init__(
        self,
        policy: Any,
        env: Any,
        slowness_coef: float = DEFAULT_SLOWNESS_COEF,
        slowness_head: int = DEFAULT_SLOWNESS_HEAD,
        **kwargs: Any,
    ) -> None:
        if not np.isfinite(slowness_coef) or slowness_coef < 0:
            raise ValueError(f"slowness_coef must be finite and >= 0, got {slowness_coef}")
        self.slowness_coef = float(slowness_coef)
        if policy == "CnnPolicy":
            policy = SlownessCnnPolicy
        if not (isinstance(policy, type) and issubclass(policy, SlownessCnnPolicy)):
            raise ValueError(
                f'SlownessPPO trains a SlownessCnnPolicy (or "CnnPolicy"), got {policy!r}; '
                "subclass SlownessCnnPolicy for another encoder"
            )
        policy_kwargs = kwargs.get("policy_kwargs") or {}
        kwargs["policy_kwargs"] = {"slowness_head": slowness_head, **policy_kwargs}
        kwargs.setdefault("rollout_buffer_class", IndexedRolloutBuffer)
        super().__init__(policy, env, **kwargs)

    def train(self) -> None:
        policy = self.policy
        policy.rollout, policy.slowness_coef = self.rollout_buffer, self.slowness_coef
        policy.slowness_losses = []
        try:
            super().train()
        finally:
            policy.rollout = None
        if policy.slowness_losses:
            mean = torch.stack(policy.slowness_losses).mean().item()
            self.logger.record("train/slowness_loss", mean)
