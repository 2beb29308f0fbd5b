"""PCA of whole images: the paper's baseline beside hSFA, with hSFA's input conventions."""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from torch_sfa import PrincipalComponents
from torch_sfa.frames import FrameSource, to_network_input
from torch_sfa.io import load_module, save_model

__all__ = ["ImagePCA"]

FILE_FORMAT = "torch-sfa/ImagePCA"
FILE_VERSION = 2  # 2: with a checksum


class ImagePCA(nn.Module):
    """Principal components of flattened (C, H, W) frames scaled to [0, 1].

    Takes frames exactly as :class:`torch_sfa.HSFA` does (uint8 pixels are divided by 255,
    channels-last arrays are accepted for fitting) and flattens them in (C, H, W) order, so
    the two models are fitted on and applied to the same numbers.

    Args:
        input_shape: (C, H, W) of the frames.
        n_components: number of components kept.
        whiten: scale each component to unit variance on the training data.

    Shape:
        input (N, C, H, W), float in [0, 1] or uint8 -> output (N, n_components) float32.
    """

    def __init__(
        self, input_shape: Sequence[int], n_components: int = 32, whiten: bool = True
    ) -> None:
        super().__init__()
        if len(input_shape) != 3 or min(input_shape) < 1:
            raise ValueError(f"input_shape must be (C, H, W), got {tuple(input_shape)}")
        self.input_shape = tuple(int(s) for s in input_shape)
        c, h, w = self.input_shape
        self.pca = PrincipalComponents(c * h * w, n_components, whiten=whiten)

    @property
    def out_features(self) -> int:
        return self.pca.n_components

    @property
    def is_fitted(self) -> bool:
        return self.pca.is_fitted

    def config(self) -> dict[str, Any]:
        """Plain-data description from which :meth:`from_config` rebuilds the module."""
        return {
            "input_shape": list(self.input_shape),
            "n_components": self.pca.n_components,
            "whiten": self.pca.whiten,
        }

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> ImagePCA:
        return cls(config["input_shape"], config["n_components"], config["whiten"])

    @torch.no_grad()
    def fit(self, frames: Any, batch_size: int = 1024) -> ImagePCA:
        """Fit on frames: (T, C, H, W) or (T, H, W, C), uint8 pixels or floats in [0, 1].

        The frames are streamed in chunks of ``batch_size``; nothing the size of the whole
        float dataset is allocated.
        """
        source = FrameSource(
            frames, self.input_shape, batch_size=batch_size, device=self.pca.mean.device
        )
        self.pca.fit(_FlatFrames(source))
        return self

    def forward(self, x: Tensor) -> Tensor:
        if x.ndim != 4 or tuple(x.shape[1:]) != self.input_shape:
            raise ValueError(
                f"expected input of shape (N, {', '.join(map(str, self.input_shape))}), "
                f"got {tuple(x.shape)}"
            )
        return self.pca(to_network_input(x).flatten(1))

    def save(self, path: str | os.PathLike) -> None:
        """Write config and tensors (no pickled code) atomically."""
        save_model(path, FILE_FORMAT, FILE_VERSION, self.config(), self.state_dict())

    @classmethod
    def load(cls, path: str | os.PathLike, map_location: Any = None) -> ImagePCA:
        """Read a file written by :meth:`save`; no code from the file is executed."""
        return load_module(path, FILE_FORMAT, FILE_VERSION, cls.from_config, map_location)


class _FlatFrames:
    """Re-iterable (n, C*H*W) chunks of a frame source, as PrincipalComponents.fit reads them."""

    def __init__(self, source: FrameSource) -> None:
        self.source = source

    def __iter__(self) -> Iterator[Tensor]:
        for chunk in self.source:
            yield chunk.x.flatten(1)
