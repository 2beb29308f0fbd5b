"""SB3 features extractors that apply a model fitted offline: hSFA and PCA.

Both take SB3's image observations however the policy preprocessed them (see
:mod:`agents.pixels`) and give the fitted model exactly the pixels it was fitted on. The
fitted model is a submodule, so its tensors are part of the policy's state dict and travel in
the SB3 model zip; its architecture travels as the extractor's extra state. ``PPO.load`` thus
rebuilds the extractor even when the file named in ``features_extractor_kwargs`` is gone.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any, ClassVar

import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, NatureCNN
from torch import Tensor, nn

from torch_sfa import HSFA, PAPER_FEATURES

from .image_pca import ImagePCA
from .pixels import PixelInput

__all__ = ["FittedFeaturesExtractor", "HSFAExtractor", "PCAExtractor", "N_FEATURES"]

N_FEATURES = PAPER_FEATURES  # assumed while a model file is missing
_EXTRA_STATE = "_extra_state"  # torch's state-dict key suffix for get_extra_state()


class FittedFeaturesExtractor(NatureCNN):
    """Base class: features of a fitted image model, frozen unless ``trainable``.

    It derives from NatureCNN only to receive SB3's ``normalized_image`` flag, which SB3 sets
    for NatureCNN and its subclasses when the policy has ``normalize_images=False``; none of
    NatureCNN's layers are built.

    Args:
        observation_space: image observations, (C, H, W) or (H, W, C), pixel bounds 0..255
            (uint8) or 0..1.
        model: a fitted model of :attr:`model_class`, or the path of one saved with its
            ``save``. A module is copied. A path that does not exist is allowed only so that
            ``PPO.load`` can rebuild the model from the saved state.
        trainable: train the model's parameters with the policy. Frozen (the default), they
            become buffers: in the state dict, outside the optimizer, run without autograd.
        normalized_image: set by SB3; True when observations arrive unscaled.
        scale: the features are multiplied by it before the policy's MLP sees them, e.g.
            1 / clip for hSFA outputs in [-1, 1] (the fitted model is left as it is).

    Shape:
        observations (N, *observation_space.shape) -> features (N, model.out_features).
    """

    model_class: ClassVar[type[nn.Module]]
    model_name: ClassVar[str]

    def __init__(
        self,
        observation_space: spaces.Space,
        model: nn.Module | str | os.PathLike,
        trainable: bool = False,
        normalized_image: bool = False,
        scale: float = 1.0,
    ) -> None:
        if not (isinstance(scale, (int, float)) and 0 < scale < float("inf")):
            raise ValueError(f"scale must be a positive finite number, got {scale!r}")
        self.scale = float(scale)
        self.model_path: str | None = None
        if isinstance(model, (str, os.PathLike)):
            self.model_path = str(model)
            model = self.model_class.load(model) if Path(model).is_file() else None
        elif isinstance(model, self.model_class):
            model = copy.deepcopy(model)
        else:
            raise TypeError(
                f"model must be a fitted {self.model_class.__name__} or the path of a saved one, "
                f"got {type(model).__name__}"
            )
        if model is not None and not model.is_fitted:
            raise ValueError(f"the {self.model_name} model is not fitted: call fit() first")
        features_dim = N_FEATURES if model is None else model.out_features
        # skips NatureCNN.__init__, which would build NatureCNN's layers
        BaseFeaturesExtractor.__init__(self, observation_space, features_dim)
        self.trainable, self.normalized_image = trainable, normalized_image
        self.model: nn.Module | None = None
        if model is not None:
            self._adopt(model)
        self.register_load_state_dict_pre_hook(_rebuild_from_saved_config)

    def _adopt(self, model: nn.Module) -> None:
        self.pixels = PixelInput.for_space(
            self._observation_space,
            model.input_shape,
            self.normalized_image,
            what=f"the {self.model_name} model"
            + (f" {self.model_path}" if self.model_path else ""),
        )
        if model.out_features != self.features_dim:
            raise ValueError(
                f"the saved {self.model_name} model has {model.out_features} features but this "
                f"policy was built for {self.features_dim}; load it with the model file present"
            )
        self.model = (model.requires_grad_(True) if self.trainable else _freeze(model)).eval()

    def train(self, mode: bool = True) -> FittedFeaturesExtractor:
        super().train(mode)
        if self.model is not None:
            self.model.eval()  # fitted models have no training-time behaviour to switch on
        return self

    def get_extra_state(self) -> dict[str, Any]:
        return {} if self.model is None else {"model_config": self.model.config()}

    def set_extra_state(self, state: dict[str, Any]) -> None:
        pass  # consumed before the tensors are loaded, by _rebuild_from_saved_config

    def forward(self, observations: Tensor) -> Tensor:
        if self.model is None:
            raise RuntimeError(
                f"{type(self).__name__} has no {self.model_name} model: {self.model_path} did not "
                "exist when the policy was built. Fit one first, or load a saved SB3 model, "
                "whose zip carries the fitted state."
            )
        x = self.pixels(observations)
        if self.trainable:
            return self._scaled(self.model(x))
        with torch.no_grad():
            return self._scaled(self.model(x))

    def _scaled(self, features: Tensor) -> Tensor:
        return features if self.scale == 1.0 else features * self.scale


def _freeze(module: nn.Module) -> nn.Module:
    """Turn every parameter of ``module`` into a buffer of the same name.

    The state dict keeps its keys, but nothing is left for the policy's optimizer to see, so
    the optimizer is the same whether the fitted model was read from its file or is rebuilt
    from a saved SB3 zip. (SB3's orthogonal initialisation re-initialises only ``nn.Linear``
    and ``nn.Conv2d`` modules, buffers too; the fitted models have none, which
    tests/test_zoo.py checks for PPO built by ``make_ppo`` and by the RL Zoo.)
    """
    for sub in module.modules():
        for name, param in list(sub.named_parameters(recurse=False)):
            delattr(sub, name)
            sub.register_buffer(name, param.detach())
    return module


def _rebuild_from_saved_config(
    extractor: FittedFeaturesExtractor, state_dict: dict[str, Any], prefix: str, *_: Any
) -> None:
    """Load-state-dict pre-hook: make the model match the architecture in the saved state."""
    saved = state_dict.get(prefix + _EXTRA_STATE)
    if not saved:
        return  # a strict load reports the missing key
    config = saved["model_config"]
    if extractor.model is not None and _architecture(extractor.model.config()) == _architecture(
        config
    ):
        return
    if extractor.trainable:
        raise RuntimeError(
            f"a trainable {type(extractor).__name__} can only be loaded with its original "
            f"{extractor.model_name} model at {extractor.model_path}: its parameters are in the "
            "optimizer, which was built before the saved state was read"
        )
    tensors = (v for k, v in state_dict.items() if k.startswith(prefix + "model."))
    device = next(tensors).device
    extractor._adopt(extractor.model_class.from_config(config).to(device))


class HSFAExtractor(FittedFeaturesExtractor):
    """The 32 slow features of a fitted :class:`torch_sfa.HSFA` (frozen by default).

    Example::

        PPO("CnnPolicy", env, policy_kwargs=dict(
            features_extractor_class=HSFAExtractor,
            features_extractor_kwargs=dict(model="models/starmaze_hsfa.pt")))
    """

    model_class = HSFA
    model_name = "hSFA"


class PCAExtractor(FittedFeaturesExtractor):
    """The whitened principal components of a fitted :class:`agents.ImagePCA` (frozen)."""

    model_class = ImagePCA
    model_name = "PCA"

    def __init__(
        self,
        observation_space: spaces.Space,
        model: ImagePCA | str | os.PathLike,
        normalized_image: bool = False,
        scale: float = 1.0,
    ) -> None:
        super().__init__(
            observation_space,
            model,
            trainable=False,
            normalized_image=normalized_image,
            scale=scale,
        )


def _architecture(config: dict[str, Any]) -> dict[str, Any]:
    """A model config without its provenance (fine-tuning record), for comparisons."""
    return {k: v for k, v in config.items() if k != "finetuned"}
