"""Receptive fields: patches of a feature map, taken with ``unfold``."""

from __future__ import annotations

from einops import rearrange
from torch import Tensor

__all__ = ["receptive_field", "output_grid"]


def output_grid(
    size: tuple[int, int], field: tuple[int, int], stride: tuple[int, int], where: str = "layer"
) -> tuple[int, int]:
    """Grid of patch positions, checking that the fields tile the input exactly.

    Along each axis, ``(size - field) / stride + 1`` must be a whole number >= 1.
    """
    grid = []
    for axis, n, f, s in zip(("rows", "cols"), size, field, stride, strict=True):
        if f < 1 or s < 1:
            raise ValueError(f"{where}: field and stride must be positive, got {field}, {stride}")
        if f > n or (n - f) % s:
            raise ValueError(
                f"{where}: receptive field {f} with stride {s} does not tile {n} {axis}: "
                f"({n} - {f}) / {s} + 1 = {(n - f) / s + 1:g} is not a whole number >= 1; "
                "choose a field and stride with (size - field) divisible by stride"
            )
        grid.append((n - f) // s + 1)
    return grid[0], grid[1]


def receptive_field(
    x: Tensor, field: tuple[int, int], stride: tuple[int, int], channels_last: bool = False
) -> Tensor:
    """Flattened patches of ``x``.

    Shape:
        x (N, C, H, W) -> (N, L, C * field_h * field_w), L = number of patch positions
        (row-major), each patch flattened channel-major like a ``conv2d`` weight, or with
        ``channels_last`` as (field_h, field_w, C), which copies channels-last maps in
        contiguous runs.
    """
    if not isinstance(x, Tensor) or x.ndim != 4:
        shape = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
        raise ValueError(f"receptive_field expects an (N, C, H, W) tensor, got {shape}")
    # Tensor.unfold makes strided views (one copy at the end); it is several times faster on
    # CPU than nn.functional.unfold's im2col followed by the transpose to (N, L, D)
    patches = x.unfold(2, field[0], stride[0]).unfold(3, field[1], stride[1])
    if channels_last:
        # "n c h w fh fw -> n (h w) (fh fw c)" (einops costs more than the copy at batch 1)
        n, c, rows, cols = patches.shape[:4]
        return patches.permute(0, 2, 3, 4, 5, 1).reshape(n, rows * cols, c * field[0] * field[1])
    return rearrange(patches, "n c h w fh fw -> n (h w) (c fh fw)")
