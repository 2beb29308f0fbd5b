"""What a run needs to be diagnosed later: per-update signals beside SB3's own losses.

SB3 logs the policy entropy, explained variance, value loss, approx_kl and clip fraction of each
update (``train/...``). :class:`TrainingDiagnostics` adds, per rollout, the rewarded episodes so
far, the advantages' standard deviation before normalisation, the share of each action and, for
features with a clip bound (hSFA), the share of feature values at that bound, under
:data:`DIAGNOSTIC_TAGS`' ``diagnostics/`` names.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

__all__ = ["DIAGNOSTIC_TAGS", "TrainingDiagnostics"]

#: the per-update TensorBoard scalars a run keeps in its records, beside the episode lengths
DIAGNOSTIC_TAGS = (
    "train/entropy_loss",
    "train/explained_variance",
    "train/value_loss",
    "train/approx_kl",
    "train/clip_fraction",
    "diagnostics/rewarded_episodes",
    "diagnostics/clip_share",
    "diagnostics/advantage_std",
)
#: the prefix of the per-action shares, ``diagnostics/action_<i>``
ACTION_TAG = "diagnostics/action_"


class TrainingDiagnostics(BaseCallback):
    """Log the rewarded episodes so far, the action shares of each rollout and the share of
    its features at the clip bound.

    Args:
        clip_bound: the features' clip bound (an hSFA's ``clip`` times any feature scale);
            None when the observations are not clipped features (no share is logged).
        rewarded: rewarded episodes before this training session (a resumed run's count).
    """

    def __init__(self, clip_bound: float | None = None, rewarded: int = 0) -> None:
        super().__init__()
        self.clip_bound, self.rewarded = clip_bound, int(rewarded)

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            episode = info.get("episode")
            if episode is not None and episode["r"] > 0:
                self.rewarded += 1
        return True

    def _on_rollout_end(self) -> None:
        buffer = self.model.rollout_buffer
        self.logger.record("diagnostics/rewarded_episodes", self.rewarded)
        # before any normalisation (SB3's happens per minibatch, a floored buffer's is done)
        raw_std = getattr(buffer, "raw_advantage_std", None)
        self.logger.record(
            "diagnostics/advantage_std",
            float(np.std(buffer.advantages)) if raw_std is None else raw_std,
        )
        if self.clip_bound is not None:
            at_bound = np.abs(buffer.observations) >= self.clip_bound * (1 - 1e-6)
            self.logger.record("diagnostics/clip_share", float(at_bound.mean()))
        if isinstance(self.model.action_space, spaces.Discrete):
            actions = buffer.actions.astype(np.int64).ravel()
            counts = np.bincount(actions, minlength=int(self.model.action_space.n))
            for i, count in enumerate(counts):
                self.logger.record(f"{ACTION_TAG}{i}", float(count / actions.size))
