"""The analysis figures: features over the layout's top view, by heading, and heading scatter.

Every function draws onto a new matplotlib figure and saves it as a PNG (Agg backend, no
display). Positions are (x, z) world coordinates drawn with x to the right and z upwards,
matching :func:`envs.top_view`; a heading h faces the (x, z) direction (cos h, -sin h).

Feature values are coloured on a diverging map, red for positive, white for zero and blue for
negative, with a symmetric range per feature (its ``percentile``-th absolute value, so that a
few outliers do not wash the colours out).
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import Normalize  # noqa: E402
from PIL import Image  # noqa: E402

from experiments.registry import PAPER_TABLE  # noqa: E402
from experiments.reporting.tables import REFERENCE_ROWS, agent_name, agent_rows, group  # noqa: E402
from experiments.runs.files import Run  # noqa: E402
from torch_sfa.io import atomic_path  # noqa: E402

__all__ = [
    "TopView",
    "heading_sectors",
    "plot_delta_values",
    "plot_diagnosis",
    "plot_feature_maps",
    "plot_heading_maps",
    "plot_heading_scatter",
    "plot_curves",
    "seed_band",
]

CMAP = "RdBu_r"  # red positive, white zero, blue negative
N_SECTORS = 6
SECTOR_WIDTH = 2 * np.pi / N_SECTORS


class TopView:
    """A layout's top-view image with its world extent, drawn faded behind the points.

    Args:
        image: (H, W, 3) uint8, row 0 at the largest z (as :func:`envs.top_view` returns).
        extent: (min_x, max_x, min_z, max_z) of the image's pixel edges.
        polygons: floor outlines, (N, 2) (x, z) corners each, drawn as thin lines.
        fade: how much of the image shows through white (0: none, 1: all).
    """

    def __init__(
        self,
        image: np.ndarray | None,
        extent: Sequence[float],
        polygons: Sequence[np.ndarray] = (),
        fade: float = 0.35,
    ) -> None:
        self.image, self.extent = image, tuple(float(e) for e in extent)
        self.polygons, self.fade = list(polygons), fade

    @classmethod
    def of(cls, env_id: str, width: int = 400) -> TopView:
        """Render the layout of ``env_id`` from above (needs :mod:`envs` and OpenGL)."""
        import envs

        image, extent = envs.top_view(env_id, width=width, show_box=False)
        return cls(image, extent, envs.floor_polygons(env_id))

    @classmethod
    def around(cls, positions: np.ndarray, margin: float = 1.0) -> TopView:
        """No image: just the bounding box of ``positions`` (for data without a layout)."""
        lo, hi = positions.min(0) - margin, positions.max(0) + margin
        return cls(None, (lo[0], hi[0], lo[1], hi[1]))

    def draw(self, ax: plt.Axes) -> None:
        if self.image is not None:
            faded = 255 - self.fade * (255 - self.image.astype(np.float32))
            ax.imshow(faded.astype(np.uint8), extent=self.extent, interpolation="nearest")
        for poly in self.polygons:
            closed = np.vstack([poly, poly[:1]])
            ax.plot(closed[:, 0], closed[:, 1], color="0.35", lw=0.6)
        ax.set_xlim(self.extent[0], self.extent[1])
        ax.set_ylim(self.extent[2], self.extent[3])
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])


def _save(fig: plt.Figure, path: str | Path, dpi: int = 90, colors: int | None = None) -> None:
    """Write ``fig`` as a PNG atomically and close it; with ``colors``, as a palette PNG.

    Tens of thousands of points coloured by value compress badly as a true-colour PNG; a
    palette of 128 colours looks the same and is several times smaller (small enough for the
    docs). Plots of translucent grey points keep true colour, which a palette would tint.
    """
    buffer = io.BytesIO()
    fig.savefig(buffer, dpi=dpi, format="png")
    plt.close(fig)
    image = Image.open(buffer).convert("RGB")
    if colors is not None:
        image = image.quantize(colors, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    with atomic_path(path) as tmp:
        image.save(tmp, format="png", optimize=True)


def _symmetric_norm(values: np.ndarray, percentile: float) -> Normalize:
    vmax = float(np.percentile(np.abs(values), percentile)) or 1.0
    return Normalize(-vmax, vmax)


def _scatter(ax: plt.Axes, positions: np.ndarray, values: np.ndarray, norm: Normalize, size):
    # draw large magnitudes last, so that strong colours are not hidden under white points
    order = np.argsort(np.abs(values))
    return ax.scatter(
        positions[order, 0],
        positions[order, 1],
        c=values[order],
        cmap=CMAP,
        norm=norm,
        s=size,
        linewidths=0,
        rasterized=True,
    )


def plot_feature_maps(
    path: str | Path,
    positions: np.ndarray,
    features: np.ndarray,
    top_view: TopView,
    title: str,
    n_features: int = 6,
    percentile: float = 99.0,
    point_size: float = 0.8,
) -> None:
    """Top views of the first ``n_features`` features, each position coloured by its value.

    Args:
        positions: (T, 2) (x, z).
        features: (T, F) with F >= n_features.
    """
    n = min(n_features, features.shape[1])
    cols = min(n, 3)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.0 * cols, 3.1 * rows), squeeze=False)
    for i, ax in enumerate(axes.flat):
        if i >= n:
            ax.axis("off")
            continue
        top_view.draw(ax)
        _scatter(
            ax, positions, features[:, i], _symmetric_norm(features[:, i], percentile), point_size
        )
        ax.set_title(f"feature {i + 1}", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path, colors=128)


def heading_sectors(headings: np.ndarray, n_sectors: int = N_SECTORS) -> np.ndarray:
    """(T,) index of the heading sector each heading falls into.

    Sector ``s`` is centred on ``s * 2 pi / n_sectors`` and spans half a sector either side, so
    sector 0 holds the headings facing +x within +-30 degrees (for 6 sectors).
    """
    width = 2 * np.pi / n_sectors
    return (np.floor(np.mod(np.asarray(headings) + width / 2, 2 * np.pi) / width)).astype(
        int
    ) % n_sectors


def plot_heading_maps(
    path: str | Path,
    positions: np.ndarray,
    headings: np.ndarray,
    values: np.ndarray,
    top_view: TopView,
    title: str,
    percentile: float = 99.0,
    point_size: float = 1.2,
) -> None:
    """One feature split into the 6 heading sectors of the paper's WallGap figure.

    Each panel shows only the frames whose heading lies in one sector; a green arrow in the
    corner points along the sector's centre heading. All panels share one colour range.

    Args:
        positions: (T, 2) (x, z); headings: (T,) radians; values: (T,) the feature.
    """
    sectors = heading_sectors(headings)
    norm = _symmetric_norm(values, percentile)
    fig, axes = plt.subplots(1, N_SECTORS, figsize=(2.4 * N_SECTORS, 2.7))
    min_x, max_x, min_z, max_z = top_view.extent
    span = min(max_x - min_x, max_z - min_z)
    for s, ax in enumerate(axes):
        top_view.draw(ax)
        mask = sectors == s
        _scatter(ax, positions[mask], values[mask], norm, point_size)
        centre = s * SECTOR_WIDTH
        dx, dz = np.cos(centre), -np.sin(centre)  # Miniworld: heading h faces (cos h, -sin h)
        length = 0.12 * span
        ox, oz = min_x + 0.14 * span, max_z - 0.14 * span
        ax.annotate(
            "",
            xy=(ox + dx * length / 2, oz + dz * length / 2),
            xytext=(ox - dx * length / 2, oz - dz * length / 2),
            arrowprops=dict(arrowstyle="-|>", color="green", lw=1.8),
        )
        ax.set_title(f"{np.degrees(centre):.0f}\u00b0 \u00b1 30\u00b0 ({mask.sum()})", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path, colors=128)


def plot_heading_scatter(
    path: str | Path, true: np.ndarray, predicted: np.ndarray, title: str
) -> None:
    """True against reconstructed heading, in degrees, with transparent points for density."""
    fig, ax = plt.subplots(figsize=(4.0, 4.0))
    alpha = float(np.clip(300.0 / max(len(true), 1), 0.01, 0.5))
    ax.scatter(
        np.degrees(true),
        np.degrees(predicted),
        s=2,
        alpha=alpha,
        color="k",
        linewidths=0,
        rasterized=True,
    )
    ax.plot([0, 360], [0, 360], color="tab:red", lw=0.8)
    ax.set_xlim(0, 360)
    ax.set_ylim(0, 360)
    ax.set_xticks(range(0, 361, 90))
    ax.set_yticks(range(0, 361, 90))
    ax.set_xlabel("true heading (degrees)")
    ax.set_ylabel("reconstructed heading (degrees)")
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    _save(fig, path)


def plot_delta_values(path: str | Path, delta: np.ndarray, title: str) -> None:
    """Bar chart of each feature's delta value (smaller is slower), log scale."""
    fig, ax = plt.subplots(figsize=(6.0, 2.8))
    ax.bar(np.arange(1, len(delta) + 1), delta, color="tab:blue")
    ax.set_yscale("log")
    ax.set_xlabel("feature")
    ax.set_ylabel("delta value (test set)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    _save(fig, path)


def plot_diagnosis(curve: dict, playback, env_id: str, path: str | Path) -> None:
    """A run's training curves (episode length and each kept diagnostic, by step) and, with a
    :class:`experiments.analysis.diagnosis.Playback`, its agent's positions over the layout."""
    from experiments.analysis.diagnosis import CURVES

    kept = curve.get("diagnostics", {})
    panels = [("mean episode length", curve["steps"], curve["values"])]
    for name, title in CURVES.items():
        if name in kept:
            values = np.asarray(kept[name]["values"])
            panels.append((title, kept[name]["steps"], -values if "entropy" in name else values))
    actions = sorted(n for n in kept if n.startswith("diagnostics/action_"))
    cols = 3
    rows = -(-(len(panels) + bool(actions) + (playback is not None)) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.8 * rows), squeeze=False)
    axes = list(axes.ravel())
    for ax, (title, steps, values) in zip(axes, panels, strict=False):
        ax.plot(steps, values, lw=0.8)
        ax.set_title(title, fontsize=9)
        ax.tick_params(labelsize=7)
    rest = axes[len(panels) :]
    if actions:
        ax = rest.pop(0)
        for name in actions:
            ax.plot(kept[name]["steps"], kept[name]["values"], lw=0.8, label=name.rsplit("_")[-1])
        ax.set_title("action shares in each rollout", fontsize=9)
        ax.legend(fontsize=7, title="action", title_fontsize=7)
        ax.tick_params(labelsize=7)
    if playback is not None:
        ax = rest.pop(0)
        TopView.of(env_id).draw(ax)
        ax.scatter(*playback.positions.T, s=1, c=playback.episode, cmap="viridis", alpha=0.3)
        ax.set_title(f"agent's positions, {len(playback.lengths)} episodes", fontsize=9)
    for ax in rest:
        ax.axis("off")
    fig.tight_layout()
    _save(fig, path)


def seed_band(
    runs: Sequence[Run], points: int = 200
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean, min and max over seeds of the curves, on a common step grid.

    Each curve is interpolated linearly inside its own logged range only; a grid point counts
    the seeds that reached it. Returns ``(steps, mean, low, high)``, grid points without any
    seed dropped.
    """
    grid = np.linspace(0, max(int(r.steps[-1]) for r in runs), points)
    curves = np.full((len(runs), points), np.nan)
    for i, run in enumerate(runs):
        inside = (grid >= run.steps[0]) & (grid <= run.steps[-1])
        curves[i, inside] = np.interp(grid[inside], run.steps, run.values)
    seen = ~np.isnan(curves).all(0)
    curves = curves[:, seen]
    return grid[seen], np.nanmean(curves, 0), np.nanmin(curves, 0), np.nanmax(curves, 0)


def plot_curves(path: Path, env: str, runs: Sequence[Run]) -> None:
    """Training curves of every agent on ``env``: mean over seeds, min-max shaded."""
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    groups = group(runs)
    for agent in agent_rows(runs):
        members = groups.get((env, agent))
        if not members:
            continue
        steps, mean, low, high = seed_band(members)
        label = f"{agent_name(agent)} ({len(members)})"
        line = ax.plot(steps, mean, lw=1.4, label=label)[0]
        ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.2, linewidth=0)
    for key, label in REFERENCE_ROWS:
        if env in PAPER_TABLE[key]:
            ax.axhline(
                PAPER_TABLE[key][env][0],
                color="0.4",
                lw=0.9,
                ls="--" if key == "random" else ":",
                label=f"{label} (paper)",
            )
    ax.set_xlabel("environment steps")
    ax.set_ylabel("mean episode length")
    ax.set_title(f"{env}: mean over seeds (number in brackets), min-max shaded", fontsize=9)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
