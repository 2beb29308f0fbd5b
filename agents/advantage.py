"""Advantage normalisation that does not turn noise into a signal: a floor under the scale.

SB3's PPO divides each minibatch's advantages by their standard deviation. Before the first
reward the advantages are value-estimation noise of order 1e-2, which that division scales to
unit size: the policy then follows noise, its entropy drifts down, and an agent that has not yet
found the target stops exploring before it does (docs/reliability.md).
:class:`FlooredAdvantageBuffer` centres each rollout's advantages and divides them by
``max(std, floor)`` instead, so that a rollout whose advantages are all smaller than the floor
moves the policy only as much as its raw advantages say, while one with a reward in it is
normalised as before.

    PPO("MlpPolicy", env, normalize_advantage=False,
        rollout_buffer_class=FlooredAdvantageBuffer,
        rollout_buffer_kwargs=dict(advantage_floor=0.05))
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from stable_baselines3.common.buffers import RolloutBuffer

__all__ = ["FlooredAdvantageBuffer"]


class FlooredAdvantageBuffer(RolloutBuffer):
    """SB3's rollout buffer whose advantages are normalised once per rollout, by
    ``max(std, advantage_floor)``; the returns (the value targets) stay as they are.

    With one minibatch per rollout (the paper's batch of 128) and a floor of 0 this is SB3's
    own normalisation. ``raw_advantage_std`` keeps the last rollout's standard deviation
    before normalisation.

    Args:
        advantage_floor: the smallest scale advantages are divided by; positive.
    """

    def __init__(self, *args: Any, advantage_floor: float, **kwargs: Any) -> None:
        if not (isinstance(advantage_floor, (int, float)) and advantage_floor > 0):
            raise ValueError(f"advantage_floor must be positive, got {advantage_floor!r}")
        super().__init__(*args, **kwargs)
        self.advantage_floor = float(advantage_floor)
        self.raw_advantage_std = float("nan")

    def compute_returns_and_advantage(self, last_values: torch.Tensor, dones: np.ndarray) -> None:
        super().compute_returns_and_advantage(last_values, dones)
        self.raw_advantage_std = float(self.advantages.std())
        scale = max(self.raw_advantage_std, self.advantage_floor)
        self.advantages = (self.advantages - self.advantages.mean()) / scale
