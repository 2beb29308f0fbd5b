"""CustomCNN: a ReLU network with hSFA's geometry, trained end to end with the policy."""

from __future__ import annotations

import torch
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import Tensor, nn

__all__ = ["CustomCNN"]


class CustomCNN(BaseFeaturesExtractor):
    """Three ReLU convolutions mirroring the paper's hSFA layers, flattened.

    (10, 10) stride (5, 5) to 32 channels, (3, 3) stride (2, 2) to 32, (1, 1) stride (1, 1)
    to 32. On 3 x 60 x 80 observations the maps are 11 x 15, 5 x 7 and 5 x 7, so the policy
    gets 32 * 5 * 7 = 1120 features. Like NatureCNN it takes the observations as the policy
    preprocessed them (scaled to [0, 1] unless ``normalize_images=False``).

    Args:
        observation_space: channel-first image observations (C, H, W).
        normalized_image: as for NatureCNN: skip the uint8 / 0..255 check of the space.

    Shape:
        observations (N, C, H, W) -> features (N, features_dim).
    """

    def __init__(self, observation_space: spaces.Space, normalized_image: bool = False) -> None:
        if not is_image_space(observation_space, normalized_image=normalized_image):
            raise ValueError(
                f"CustomCNN needs channel-first image observations, got {observation_space}; "
                "for already normalized images pass normalized_image=True"
            )
        cnn = nn.Sequential(
            nn.Conv2d(observation_space.shape[0], 32, kernel_size=10, stride=5),
            nn.ReLU(),
            nn.Conv2d(32, 32, kernel_size=3, stride=2),
            nn.ReLU(),
            nn.Conv2d(32, 32, kernel_size=1, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            features_dim = cnn(torch.zeros(1, *observation_space.shape)).shape[1]
        super().__init__(observation_space, features_dim)
        self.cnn = cnn

    def forward(self, observations: Tensor) -> Tensor:
        return self.cnn(observations)
