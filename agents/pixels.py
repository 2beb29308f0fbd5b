"""How image observations reach a features extractor, and how to undo it.

SB3 hands a features extractor its observations after ``preprocess_obs``: an image space
(uint8, bounds 0..255) is divided by 255 when the policy has ``normalize_images=True`` and
passed on as raw floats otherwise; every other Box is passed on unscaled. SB3 tells NatureCNN
(and its subclasses) which case applies through the ``normalized_image`` keyword, which it sets
to True exactly when the policy does not normalize. :class:`PixelInput` turns such a batch back
into what a fitted model expects: (N, C, H, W) float32 pixels in [0, 1], contiguous.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from torch import Tensor

__all__ = ["PixelInput"]


@dataclass(frozen=True)
class PixelInput:
    """Maps observation batches of one space to (N, C, H, W) pixels in [0, 1].

    Attributes:
        channels_last: the observations are (N, H, W, C) and are permuted.
        divisor: 255.0 when the batch arrives in pixel units, None when already in [0, 1].
    """

    channels_last: bool
    divisor: float | None

    @classmethod
    def for_space(
        cls,
        observation_space: spaces.Space,
        input_shape: tuple[int, int, int],
        normalized_image: bool = False,
        what: str = "the model",
    ) -> PixelInput:
        """The conversion for ``observation_space`` into frames of ``input_shape`` (C, H, W).

        Args:
            observation_space: the space the policy (or VecEnv) delivers.
            input_shape: (C, H, W) the fitted model was fitted on.
            normalized_image: SB3's flag: True when ``preprocess_obs`` did not divide by 255.
            what: names the model in error messages.

        Raises:
            ValueError: the space is not an image of ``input_shape`` (either layout), or its
                bounds are neither 0..255 nor 0..1, so the pixel scale is unknown.
        """
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 3:
            raise ValueError(
                f"{what} needs image observations (a 3-d Box), got {observation_space}"
            )
        shape = tuple(observation_space.shape)
        c, h, w = input_shape
        if shape == (c, h, w):
            channels_last = False
        elif shape == (h, w, c):
            channels_last = True
        else:
            raise ValueError(
                f"{what} was fitted on frames of shape (C, H, W) = {tuple(input_shape)}, but the "
                f"observations have shape {shape}: fit a model on frames of this environment"
            )
        if not normalized_image and is_image_space(observation_space):
            return cls(channels_last, None)  # preprocess_obs divided by 255 already
        low, high = observation_space.low, observation_space.high
        if np.all(low == 0) and np.all(high == 255):
            return cls(channels_last, 255.0)
        if np.all(low == 0) and np.all(high == 1):
            return cls(channels_last, None)
        raise ValueError(
            f"{what} needs pixel observations bounded by 0..255 or 0..1, got bounds "
            f"{low.min()}..{high.max()}: the pixel scale is unknown"
        )

    def __call__(self, obs: Tensor) -> Tensor:
        """(N, C, H, W) or (N, H, W, C) observations -> (N, C, H, W) float32 in [0, 1]."""
        x = obs.float()
        if self.channels_last:
            x = x.permute(0, 3, 1, 2)
        if self.divisor is not None:
            x = x / self.divisor  # the same operation as SB3's and torch-sfa's uint8 scaling
        return x.contiguous()
