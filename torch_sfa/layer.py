"""One hSFA layer ("a step of quadratic SFA"): patches -> SFA -> expansion -> SFA -> clip."""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Integral

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .checks import check_count, check_non_negative
from .expansion import QuadraticExpansion
from .receptive_field import output_grid, receptive_field
from .sfa import NotFittedError, SlowFeatureAnalysis

__all__ = ["HSFALayer", "LayerConfig"]


@dataclass(frozen=True)
class LayerConfig:
    """Geometry of one layer. ``field=None`` makes a fully connected (top) layer.

    Attributes:
        n_components: output channels (the reduction keeps as many).
        field: receptive field (rows, cols), or None for the whole input.
        stride: (rows, cols) between fields; defaults to ``field``.
        degree: degree of the polynomial expansion.
    """

    n_components: int = 32
    field: tuple[int, int] | None = None
    stride: tuple[int, int] | None = None
    degree: int = 2

    def __post_init__(self) -> None:
        check_count(self.n_components, "LayerConfig.n_components")
        check_count(self.degree, "LayerConfig.degree")
        for name in ("field", "stride"):
            value = getattr(self, name)
            if value is not None and (
                not isinstance(value, (tuple, list))
                or len(value) != 2
                or any(isinstance(v, bool) or not isinstance(v, Integral) for v in value)
            ):
                raise ValueError(
                    f"LayerConfig.{name} must be (rows, cols) whole numbers or None, got {value!r}"
                )

    def to_dict(self) -> dict:
        return {
            "n_components": self.n_components,
            "field": None if self.field is None else list(self.field),
            "stride": None if self.stride is None else list(self.stride),
            "degree": self.degree,
        }

    @classmethod
    def from_dict(cls, d: dict) -> LayerConfig:
        return cls(
            n_components=d["n_components"],
            field=None if d.get("field") is None else tuple(d["field"]),
            stride=None if d.get("stride") is None else tuple(d["stride"]),
            degree=d.get("degree", 2),
        )


class HSFALayer(nn.Module):
    """A quadratic SFA step over receptive fields, with weights shared by all positions.

    For each patch: linear SFA down to ``n_components``, all monomials up to ``degree``,
    Gaussian noise (while fitting only), linear SFA to ``n_components``, clipping to
    ``[-clip, clip]``. Statistics of all patch positions are pooled.

    Args:
        in_shape: (C, H, W) of the input feature map.
        config: the layer's geometry.
        noise_std: standard deviation of the noise added to the expansion while fitting.
        clip: bound of the output clipping.
        name: used in error messages ("layer 2").

    Shape:
        input (N, C, H, W) -> output (N, n_components, rows, cols) for a layer with receptive
        fields, (N, n_components) for a fully connected layer.
    """

    #: up to this many patch values per batch, the first SFA runs on copied patches, beyond
    #: it as a strided convolution (fewer, larger kernels): on the project machine the
    #: convolution is faster from 4 frames of the paper's first layer on (2**17 = 2.6 frames)
    patch_copy_limit = 2**17

    def __init__(
        self,
        in_shape: tuple[int, int, int],
        config: LayerConfig,
        noise_std: float = 0.01,
        clip: float = 4.0,
        name: str = "layer",
    ) -> None:
        super().__init__()
        c, h, w = in_shape
        self.in_shape, self.config, self.name = tuple(in_shape), config, name
        self.noise_std = check_non_negative(noise_std, "noise_std")
        self.clip = check_non_negative(clip, "clip", positive=True)
        n = config.n_components
        if config.field is None:
            self.field = self.stride = None
            self.grid = (1, 1)
            in_features = c * h * w
            self.out_shape: tuple[int, ...] = (n,)
        else:
            self.field = tuple(config.field)
            self.stride = tuple(config.stride or config.field)
            self.grid = output_grid((h, w), self.field, self.stride, where=name)
            in_features = c * self.field[0] * self.field[1]
            self.out_shape = (n, *self.grid)
        if n > in_features:
            raise ValueError(
                f"{name}: {n} components from {in_features}-dimensional patches is impossible; "
                "use a larger receptive field or fewer components"
            )
        self.reduce = SlowFeatureAnalysis(in_features, n)
        self.expand = QuadraticExpansion(n, config.degree)
        self.extract = SlowFeatureAnalysis(self.expand.out_features, n)
        self._register_folded()

    @property
    def n_positions(self) -> int:
        return self.grid[0] * self.grid[1]

    @torch.no_grad()
    def fold_weights(self) -> None:
        """Renew :attr:`patch_weight` and :attr:`folded` from the SFAs' weights.

        Done by fitting, loading and freezing, and by the forward when a frozen weight was
        written in place since (its version counter moved). Writes through ``tensor.data``
        bypass that counter: call this after them.
        """
        self.patch_weight = self._patch_weight()
        self.folded = self._folded()
        self._folded_key = self._weights_key()

    def __setstate__(self, state: dict) -> None:  # layers pickled before the folded buffers
        super().__setstate__(state)
        if "folded" not in self._buffers:
            self._register_folded()

    def _register_folded(self) -> None:
        """The forward's re-laid-out copies of the frozen weights: buffers (moved by .to(),
        never saved), renewed by fold_weights() after a fit or a load."""
        self.register_buffer("patch_weight", self._patch_weight(), persistent=False)
        self.register_buffer("folded", self._folded(), persistent=False)
        self._folded_key = self._weights_key()
        self.register_load_state_dict_post_hook(_fold_after_load)

    def _weights_key(self) -> tuple:
        return _key(self.reduce.weight, self.extract.weight, self.extract.bias)

    def _forward_weights(self) -> tuple[Tensor, Tensor | None]:
        """(patch weight, folded or None) for the forward: the buffers while the weights are
        frozen (renewed first if one changed in place), built afresh while autograd tracks
        them, so that gradients flow through the folding."""
        modules = self._modules  # direct lookups: this runs three times per frame at batch 1
        w_reduce, w_extract = modules["reduce"].weight, modules["extract"].weight
        b_extract = modules["extract"].bias
        degree_two = modules["expand"].degree == 2
        if w_reduce.requires_grad or w_extract.requires_grad or b_extract.requires_grad:
            return self._patch_weight(), self._folded() if degree_two else None
        if not torch.compiler.is_compiling() and (
            _key(w_reduce, w_extract, b_extract) != self._folded_key
        ):
            self.fold_weights()
        buffers = self._buffers
        return buffers["patch_weight"], buffers["folded"] if degree_two else None

    def _patch_weight(self) -> Tensor:
        """(field_h * field_w * C, n): the first SFA's weight in channels-last patch order."""
        if self.field is None:
            return self.reduce.weight.new_zeros(0)
        kernel = self.reduce.weight.view(-1, self.in_shape[0], *self.field)
        return kernel.permute(2, 3, 1, 0).reshape(-1, kernel.shape[0]).contiguous()

    def _folded(self) -> Tensor:
        """The second SFA folded into the expansion (:meth:`QuadraticExpansion.fold`)."""
        if self.expand.degree != 2:
            return self.extract.weight.new_zeros(0)
        return self.expand.fold(self.extract.weight, self.extract.bias)

    def patches(self, x: Tensor) -> Tensor:
        """(N, C, H, W) -> (N, L, D) flattened receptive fields (L = 1 when fully connected)."""
        if self.field is None:
            return x.reshape(x.shape[0], 1, self.reduce.in_features)
        return receptive_field(x, self.field, self.stride)

    def reduced(self, x: Tensor) -> Tensor:
        """(N, C, H, W) -> (N, L, n_components): the first SFA applied to every patch."""
        if not self.reduce.is_fitted:
            self.reduce(x)  # raises NotFittedError
        return self._reduced(x, self._forward_weights()[0])

    def _reduced(self, x: Tensor, patch_weight: Tensor) -> Tensor:
        reduce, n = self.reduce, x.shape[0]
        if self.field is None:
            return F.linear(x.reshape(n, 1, reduce.in_features), reduce.weight, reduce.bias)
        kernel = reduce.weight.view(-1, self.in_shape[0], *self.field)
        if n * self.n_positions * reduce.in_features <= self.patch_copy_limit:
            # patches flattened channel-last (contiguous runs in the channels-last maps
            # that frames and layer outputs arrive in) against the weight in that order
            p = receptive_field(x, self.field, self.stride, channels_last=True)
            y = torch.addmm(reduce.bias, p.reshape(-1, reduce.in_features), patch_weight)
            return y.view(n, self.n_positions, reduce.n_components)
        # a shared linear map over all patches is a strided convolution; permute + reshape
        # is "n c h w -> n (h w) c" (einops costs more than the kernels at batch 1)
        y = F.conv2d(x, kernel, reduce.bias, stride=self.stride)
        return y.permute(0, 2, 3, 1).reshape(n, self.n_positions, y.shape[1])

    def expanded(self, x: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """(N, C, H, W) -> (N, L, expanded): with noise when a generator is given (fitting)."""
        e = self.expand(self.reduced(x))
        if generator is not None and self.noise_std > 0:
            noise = torch.randn(e.shape, generator=generator, device=e.device, dtype=e.dtype)
            e = e + self.noise_std * noise
        return e

    def forward(self, x: Tensor) -> Tensor:
        if not (self.reduce.is_fitted and self.extract.is_fitted):
            raise NotFittedError(f"{self.name} is not fitted: fit the HSFA it belongs to first")
        return self._forward(x)

    def _forward(self, x: Tensor) -> Tensor:
        """:meth:`forward` without the check that the layer is fitted."""
        extract = self.extract
        patch_weight, folded = self._forward_weights()
        # extract(expand(...)), computed without the wide expanded tensor
        e = self.expand.linear(self._reduced(x, patch_weight), extract.weight, extract.bias, folded)
        y = e.clamp_(-self.clip, self.clip)
        if self.field is None:
            return y[:, 0]
        # "n (h w) c -> n c h w" as a view: channels-last strides, which the next layer's
        # convolution takes as they are
        return y.view(x.shape[0], *self.grid, extract.n_components).permute(0, 3, 1, 2)

    def extra_repr(self) -> str:
        return (
            f"name={self.name!r}, in_shape={self.in_shape}, field={self.field}, "
            f"stride={self.stride}, out_shape={self.out_shape}"
        )


def _fold_after_load(layer: HSFALayer, incompatible_keys: object) -> None:
    layer.fold_weights()


def _key(*tensors: Tensor) -> tuple:
    """What changes when a tensor is written in place or replaced: version and address."""
    return tuple((t._version, t.data_ptr()) for t in tensors)
