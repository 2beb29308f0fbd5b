"""Hierarchical SFA: a stack of quadratic SFA layers fitted bottom-up in closed form."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import asdict, fields
from typing import Any

import torch
from torch import Tensor, nn
from tqdm.auto import tqdm

from .checks import check_finite
from .finetune import FinetuneResult, finetune
from .frames import Chunk, FrameSource, to_network_input
from .io import load_module, save_model
from .layer import HSFALayer, LayerConfig
from .sfa import NotFittedError
from .statistics import SlownessStatistics

__all__ = ["HSFA", "FILE_FORMAT", "FILE_VERSION", "PAPER_FEATURES"]

FILE_FORMAT = "torch-sfa/HSFA"
FILE_VERSION = 2  # 2: with a checksum
#: the slow features of the paper's network (its top layer's outputs)
PAPER_FEATURES = 32
_HALF_DTYPES = (torch.float16, torch.bfloat16)


class HSFA(nn.Module):
    """Hierarchical slow feature analysis on images.

    Layers with receptive fields, then a fully connected top layer, each a quadratic SFA
    step (see :class:`HSFALayer`). Fitted layer by layer with :meth:`fit`; afterwards an
    ordinary differentiable module.

    Args:
        input_shape: (C, H, W) of the frames.
        layers: the layers bottom-up; the last must be fully connected (``field=None``).
        noise_std: noise added to each expansion while fitting.
        clip: outputs of every layer are clipped to ``[-clip, clip]``.

    Shape:
        input (N, C, H, W), float in [0, 1] or uint8 pixels (divided by 255) ->
        output (N, out_features) float32. Float input beyond twice the range seen in
        fitting (``input_max``; e.g. floats in 0..255 for a model fitted on uint8 frames) is
        refused with a ValueError.
    """

    #: larger batches run in chunks of this many frames. Per-frame speed levels off below
    #: it, and small temporaries are reused by the C allocator where large ones are mapped
    #: afresh, page by page, on every call (up to 2.7x slower at batch 256 on a 2-core CPU)
    chunk_frames = 32

    def __init__(
        self,
        input_shape: Sequence[int],
        layers: Sequence[LayerConfig],
        noise_std: float = 0.01,
        clip: float = 4.0,
    ) -> None:
        super().__init__()
        if len(input_shape) != 3 or min(input_shape) < 1:
            raise ValueError(f"input_shape must be (C, H, W), got {tuple(input_shape)}")
        if not layers or layers[-1].field is not None:
            raise ValueError("the last layer must be fully connected (field=None)")
        if any(cfg.field is None for cfg in layers[:-1]):
            raise ValueError("only the last layer can be fully connected")
        self.input_shape = tuple(int(s) for s in input_shape)
        self.layer_configs = tuple(layers)
        self.noise_std, self.clip = float(noise_std), float(clip)
        shape: tuple[int, ...] = self.input_shape
        modules = []
        for i, cfg in enumerate(layers):
            layer = HSFALayer(shape, cfg, noise_std, clip, name=f"layer {i + 1}")
            modules.append(layer)
            shape = layer.out_shape
        self.layers = nn.ModuleList(modules)
        self.out_features = layers[-1].n_components
        #: the largest absolute network input (pixels after uint8 scaling) seen in fitting;
        #: float input far beyond it is refused (None: not recorded, nothing is checked)
        self.input_max: float | None = None
        self.input_min: float | None = None  # the fitting frames' smallest value
        self._scale_checked = False
        #: what :meth:`finetune` did (saved with the model), None for a closed-form fit
        self.finetune_result: FinetuneResult | None = None

    @classmethod
    def paper(
        cls, input_shape: Sequence[int] = (3, 60, 80), n_components: int = PAPER_FEATURES
    ) -> HSFA:
        """The unfitted network of Lange et al.: (10,10)/(5,5), (3,3)/(2,3), fully connected.

        On 60 x 80 x 3 frames its layers output 11 x 15 x 32, 5 x 5 x 32 and 32 features.
        """
        return cls(
            input_shape,
            [
                LayerConfig(32, field=(10, 10), stride=(5, 5)),
                LayerConfig(32, field=(3, 3), stride=(2, 3)),
                LayerConfig(n_components),
            ],
            noise_std=0.01,
        )

    @property
    def is_fitted(self) -> bool:
        return all(layer.extract.is_fitted for layer in self.layers)

    @property
    def delta_values(self) -> Tensor:
        """(out_features,) delta values of the outputs on the training data, ascending
        (unless the outputs were rotated since, :meth:`rotate_outputs_`)."""
        return self.layers[-1].extract.delta

    def requires_grad_(self, requires_grad: bool = True) -> HSFA:
        """Make the weights trainable or frozen; freezing folds the (maybe trained) weights."""
        super().requires_grad_(requires_grad)
        if not requires_grad:
            for layer in self.layers:
                layer.fold_weights()
        return self

    def __setstate__(self, state: dict) -> None:  # networks pickled before fine-tuning existed
        super().__setstate__(state)
        self.__dict__.setdefault("finetune_result", None)

    def config(self) -> dict[str, Any]:
        """Plain-data description from which :meth:`from_config` rebuilds the network."""
        return {
            "input_shape": list(self.input_shape),
            "layers": [cfg.to_dict() for cfg in self.layer_configs],
            "noise_std": self.noise_std,
            "clip": self.clip,
            "input_max": self.input_max,
            "input_min": self.input_min,
            "finetuned": None if self.finetune_result is None else asdict(self.finetune_result),
        }

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> HSFA:
        model = cls(
            config["input_shape"],
            [LayerConfig.from_dict(d) for d in config["layers"]],
            noise_std=config["noise_std"],
            clip=config["clip"],
        )
        input_max = config.get("input_max")  # files written before it was recorded lack it
        if input_max is not None and not (isinstance(input_max, (int, float)) and input_max > 0):
            raise ValueError(f"input_max must be a positive number, got {input_max!r}")
        model.input_max = None if input_max is None else float(input_max)
        input_min = config.get("input_min")  # files written before it was recorded lack it
        if input_min is not None and not isinstance(input_min, (int, float)):
            raise ValueError(f"input_min must be a number, got {input_min!r}")
        model.input_min = None if input_min is None else float(input_min)
        finetuned = config.get("finetuned")
        if finetuned is not None:  # fields a later version may add are left out
            known = {f.name for f in fields(FinetuneResult)}
            finetuned = FinetuneResult(**{k: v for k, v in finetuned.items() if k in known})
        model.finetune_result = finetuned
        return model

    def check_input(self, x: Tensor) -> None:
        """Raise a ValueError naming the problem if ``x`` is not a (N, C, H, W) batch."""
        if not isinstance(x, Tensor):
            raise TypeError(
                f"expected a torch.Tensor, got {type(x).__name__}; pass torch.as_tensor(x)"
            )
        if not (x.dtype == torch.uint8 or x.is_floating_point()):
            raise TypeError(
                f"expected uint8 pixels or float frames, got {x.dtype}; pass pixels as "
                "x.to(torch.uint8), or floats scaled as the fitting frames were"
            )
        if x.ndim != 4 or tuple(x.shape[1:]) != self.input_shape:
            c, h, w = self.input_shape
            hint = ""
            if x.ndim == 4 and tuple(x.shape[1:]) == (h, w, c):
                hint = "; the batch looks channels-last: pass x.permute(0, 3, 1, 2)"
            elif x.ndim == 3 and tuple(x.shape) == self.input_shape:
                hint = "; a single frame needs a batch axis: x[None]"
            raise ValueError(
                f"expected input of shape (N, {c}, {h}, {w}), got {tuple(x.shape)}{hint}"
            )

    def _apply(self, fn, recurse: bool = True) -> HSFA:
        # .to(), .half(), .bfloat16() all pass through here: refuse a half dtype before any
        # tensor is moved, so the model stays as it was
        dtype = fn(torch.zeros(1)).dtype
        if dtype in _HALF_DTYPES:
            raise ValueError(
                f"an hSFA in {dtype} loses its features: the quadratic expansions and "
                "whitening need float32's precision (features of a float32 and a bfloat16 "
                "copy correlate as little as 0.75); keep the model in float32 or float64 and "
                f"cast its output instead: model(x).to({dtype})"
            )
        return super()._apply(fn, recurse)

    @property
    def _dtype(self) -> torch.dtype:
        """The floating dtype of the weights (float32 unless moved with ``.to()``)."""
        return self.layers[0].reduce.weight.dtype

    def forward(self, x: Tensor) -> Tensor:
        self._check_ready(x)
        if len(x) == 0:
            return self._empty_outputs(x)[-1]
        if len(x) > self.chunk_frames:
            return torch.cat([self._forward(part) for part in x.split(self.chunk_frames)])
        return self._forward(x)

    def _forward(self, x: Tensor) -> Tensor:
        y = to_network_input(x, self._dtype)
        for layer in self.layers:
            y = layer._forward(y)  # unlike _layer_outputs, keeps no output but the last
        return y

    def layer_outputs(self, x: Tensor) -> list[Tensor]:
        """Every layer's output, bottom-up, e.g. to see where the hierarchy keeps a variable.

        Shape:
            (N, C, H, W) frames -> one tensor per layer: (N, *layer.out_shape), i.e.
            (N, channels, rows, cols) for a layer with receptive fields and (N, features) for
            the top layer, whose output is :meth:`forward`'s.
        """
        self._check_ready(x)
        if len(x) == 0:
            return self._empty_outputs(x)
        parts = [self._layer_outputs(part) for part in x.split(self.chunk_frames)]
        return [torch.cat(outputs) for outputs in zip(*parts, strict=True)]

    def _empty_outputs(self, x: Tensor) -> list[Tensor]:
        return [x.new_zeros(0, *layer.out_shape, dtype=self._dtype) for layer in self.layers]

    def _layer_outputs(self, x: Tensor) -> list[Tensor]:
        outputs, y = [], to_network_input(x, self._dtype)
        for layer in self.layers:
            y = layer._forward(y)
            outputs.append(y)
        return outputs

    def _check_ready(self, x: Tensor) -> None:
        self.check_input(x)
        if not self.is_fitted:
            raise NotFittedError("HSFA is not fitted: call fit() or HSFA.load() first")
        if self.input_max is None:
            return
        if x.dtype == torch.uint8 and self.input_max > 2.0:
            raise ValueError(
                f"this hSFA was fitted on floats up to {self.input_max:.4g}, but got uint8 "
                "pixels, which it divides by 255: pass them as x.float(), as it was fitted"
            )
        # reading a value syncs a GPU: there, only the first batch is checked
        if x.is_floating_point() and (x.device.type == "cpu" or not self._scale_checked):
            self._check_scale(x)

    def _check_scale(self, x: Tensor) -> None:
        if torch.compiler.is_compiling():
            return
        low, high = torch.aminmax(x.detach()) if x.numel() else (x.new_zeros(()),) * 2
        peak, low = max(float(high), -float(low)), float(low)
        self._scale_checked = True
        if not math.isfinite(peak):
            check_finite(x, "the frames", unit="frame", fix="clean them")
        if self.input_min is not None and self.input_min >= 0 and low < -self.input_max / 100:
            raise ValueError(
                f"this hSFA was fitted on non-negative inputs (0 to {self.input_max:.4g}) but got "
                f"values down to {low:.4g}: pass the frames as they were fitted (uint8, or "
                "floats in [0, 1]), not centred or scaled to [-1, 1]"
            )
        if 0 < peak < self.input_max / 100:  # e.g. pixels divided by 255 twice
            raise ValueError(
                f"this hSFA was fitted on inputs up to {self.input_max:.4g} but got floats up "
                f"to only {peak:.4g} (a hundredth of that): were they divided by 255 twice? "
                "scale the input as the fitting data was"
            )
        if peak <= 2 * self.input_max + 1e-6:
            return
        if self.input_max <= 1.5:
            raise ValueError(
                f"this hSFA was fitted on pixels in [0, 1] (uint8 frames, which it divides by "
                f"255, or floats in [0, 1]) but got floats up to {peak:.4g}: pass the uint8 "
                "frames as they are, or divide the floats by 255"
            )
        raise ValueError(
            f"this hSFA was fitted on inputs up to {self.input_max:.4g} but got values up to "
            f"{peak:.4g}: scale the input as the fitting data was"
        )

    @torch.no_grad()
    def fit(
        self,
        frames: Any,
        episode_starts: Any = None,
        sample_weights: Any = None,
        *,
        batch_size: int = 256,
        seed: int = 0,
        sampled_noise: bool = False,
        layout: str | None = None,
        progress: bool = True,
    ) -> HSFA:
        """Fit all layers bottom-up on a time-ordered video.

        Each layer is fitted on the outputs of the fitted layers below; those outputs are
        computed once per layer and kept (about 21 KB per frame for the paper's first layer),
        so the raw frames are read three times in all.

        Args:
            frames: (T, C, H, W) or channels-last (T, H, W, C) array or tensor, uint8 pixels or
                floats, any strides; or a re-iterable of chunks (each an array or a
                ``(frames, episode_starts[, sample_weights])`` tuple) for data that streams.
            episode_starts: (T,) bool, True at the first frame of each episode.
            sample_weights: (T,) non-negative per-frame weights of the temporal differences
                (learning-rate adaptation; a difference gets the geometric mean).
            batch_size: frames per chunk.
            seed: seed of the fitting noise when it is sampled.
            sampled_noise: draw the Gaussian noise that regularises each layer's second SFA.
                By default its expectation is added to the statistics instead (``noise_std**2``
                on the covariance's diagonal, twice that on the differences'), which is what
                the noise does on average, costs nothing and is deterministic.
            layout: "NCHW" or "NHWC": the frames' axis order, needed only where the shape
                fits both (C = H = W); :meth:`forward` always takes (N, C, H, W).
            progress: show a progress bar.

        Returns:
            self
        """
        device = self.layers[0].reduce.mean.device
        source: Any = FrameSource(
            frames, self.input_shape, episode_starts, sample_weights, batch_size, device, layout
        )
        if source.n_frames is not None:
            self._check_enough_frames(source.n_frames)
        generator = torch.Generator(device).manual_seed(seed)
        n_passes = 3 * len(self.layers) - 1
        total = None if source.n_frames is None else source.n_frames * n_passes
        was_training = self.training
        self.eval()
        peak = [0.0, math.inf]  # the largest absolute and the smallest input (first pass)
        with tqdm(total=total, unit="frame", disable=not progress, desc="hSFA fit") as bar:
            for i, layer in enumerate(self.layers):
                where = f"layer {i + 1}/{len(self.layers)}"
                bar.set_description(f"hSFA {where} reduce")
                stats = self._accumulate(
                    source, layer.reduce.in_features, layer.patches, bar, peak if i == 0 else None
                )
                layer.reduce.fit_statistics(stats, name=f"{layer.name} reduction SFA")
                layer.fold_weights()
                if bar.total is None and source.n_frames is not None:
                    bar.total = source.n_frames * n_passes
                bar.set_description(f"hSFA {where} extract")
                noise = generator if sampled_noise else None
                stats = self._accumulate(
                    source,
                    layer.extract.in_features,
                    lambda x, layer=layer, noise=noise: layer.expanded(x, noise),
                    bar,
                )
                if not sampled_noise:
                    stats.add_noise(layer.noise_std)
                layer.extract.fit_statistics(stats, name=f"{layer.name} SFA")
                layer.fold_weights()
                if i + 1 < len(self.layers):
                    bar.set_description(f"hSFA {where} output")
                    source = self._cache_outputs(source, layer, bar)
        self.train(was_training)
        self.input_max, self.input_min, self._scale_checked = peak[0], peak[1], False
        self.finetune_result = None  # a fresh closed-form fit
        return self

    def finetune(self, frames: Any, episode_starts: Any = None, **kwargs: Any) -> HSFA:
        """Fine-tune the fitted network end to end by gradient; see :func:`torch_sfa.finetune`
        for the objective and the keyword arguments. Returns self; ``self.finetune_result``
        says what was done."""
        finetune(self, frames, episode_starts, **kwargs)
        return self

    @torch.no_grad()
    def rotate_outputs_(self, rotation: Tensor) -> HSFA:
        """Make the network's features ``features @ rotation``, ``rotation`` orthogonal (F, F),
        by rotating the top SFA before its clipping (see :meth:`SlowFeatureAnalysis.rotate_`;
        the clipped outputs change where a feature or its rotation passes the bound); e.g.
        to align a refit with earlier features (:func:`torch_sfa.orthogonal_alignment`)."""
        top = self.layers[-1]
        f = top.extract.n_components
        if isinstance(rotation, Tensor) and rotation.shape == (f, f):
            r = rotation.detach().double().cpu()
            error = float((r.T @ r - torch.eye(f, dtype=r.dtype)).abs().max())
            if not error <= 1e-3:  # also NaN
                raise ValueError(
                    f"the rotation is not orthogonal (|R^T R - I| reaches {error:.3g}), so the "
                    "features would lose their unit variance and decorrelation: pass an "
                    "orthogonal matrix, e.g. from torch_sfa.orthogonal_alignment"
                )
        top.extract.rotate_(rotation)
        top.fold_weights()
        return self

    @property
    def dropped_directions(self) -> dict[str, int]:
        """Input directions each SFA of the last :meth:`fit` dropped as degenerate (below the
        statistics' precision, see :func:`torch_sfa.solve_sfa`); SFAs that dropped none are
        left out. Empty after :meth:`load`."""
        dropped = {}
        for layer in self.layers:
            for part, sfa in (("reduction SFA", layer.reduce), ("SFA", layer.extract)):
                if sfa.input_rank is not None and sfa.input_rank < sfa.in_features:
                    dropped[f"{layer.name} {part}"] = sfa.in_features - sfa.input_rank
        return dropped

    def min_frames(self) -> int:
        """Fewest frames for which every SFA of the network sees more samples than dimensions."""
        return max(
            sfa.in_features // layer.n_positions + 1
            for layer in self.layers
            for sfa in (layer.reduce, layer.extract)
        )

    def _check_enough_frames(self, n_frames: int) -> None:
        need = self.min_frames()
        if n_frames < need:
            raise ValueError(
                f"too few frames: got {n_frames}, this network needs at least {need} (each SFA "
                "must see more samples than its input has dimensions); fit on more frames"
            )

    @staticmethod
    def _accumulate(source, dim: int, transform, bar, peak=None) -> SlownessStatistics:
        stats = SlownessStatistics(dim)
        for chunk in source:
            if peak is not None:
                low, high = torch.aminmax(chunk.x)
                peak[0] = max(peak[0], float(high), -float(low))
                peak[1] = min(peak[1], float(low))
            stats.update(transform(chunk.x), chunk.episode_starts, chunk.sample_weights)
            bar.update(chunk.x.shape[0])
        return stats

    @staticmethod
    def _cache_outputs(source, layer: HSFALayer, bar) -> list[Chunk]:
        cached = []
        for chunk in source:
            cached.append(Chunk(layer(chunk.x), chunk.episode_starts, chunk.sample_weights, 0))
            bar.update(chunk.x.shape[0])
        return cached

    def save(self, path: str | os.PathLike) -> None:
        """Write the network (plain config + tensors, no pickled code) atomically."""
        save_model(path, FILE_FORMAT, FILE_VERSION, self.config(), self.state_dict())

    @classmethod
    def load(cls, path: str | os.PathLike, map_location: Any = None) -> HSFA:
        """Read a network written by :meth:`save`; no code from the file is executed."""
        return load_module(path, FILE_FORMAT, FILE_VERSION, cls.from_config, map_location)
