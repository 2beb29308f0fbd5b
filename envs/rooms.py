"""A Miniworld room with its own texture on every wall.

Upstream ``Room`` draws all its walls with one texture. :class:`PerWallTextureRoom` takes one
texture name per outline edge: edge ``i`` runs from ``outline[i]`` to ``outline[i + 1]``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from miniworld.miniworld import Room
from miniworld.opengl import Texture
from pyglet.gl import (
    GL_POLYGON,
    GL_QUADS,
    glBegin,
    glColor3f,
    glEnd,
    glNormal3f,
    glTexCoord2f,
    glVertex3f,
)


def _distance_to_segments(points: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Distances from each of (P, 2) points to each of (E, 2)-(E, 2) segments: (P, E)."""
    seg = ends - starts  # (E, 2)
    rel = points[:, None, :] - starts[None, :, :]  # (P, E, 2)
    t = np.clip(np.einsum("pec,ec->pe", rel, seg) / np.einsum("ec,ec->e", seg, seg), 0.0, 1.0)
    closest = starts[None] + t[..., None] * seg[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=-1)


class PerWallTextureRoom(Room):
    """``Room`` whose wall ``i`` (outline edge ``i``) uses ``wall_texs[i]``.

    All wall textures must have the same size in texels, because Miniworld computes the wall
    texture coordinates once from the room's first wall texture.

    Args:
        outline: (N, 2) corner (x, z) coordinates, in Miniworld's order.
        wall_texs: N texture names, one per edge.
        **kwargs: passed to ``Room`` (``floor_tex``, ``ceil_tex``, ``wall_height``, ...).
    """

    def __init__(self, outline: np.ndarray, wall_texs: Sequence[str], **kwargs):
        if len(wall_texs) != len(outline):
            raise ValueError(f"need one texture per wall: {len(outline)}, got {len(wall_texs)}")
        super().__init__(outline, wall_tex=wall_texs[0], **kwargs)
        self.wall_tex_names = list(wall_texs)

    def _gen_static_data(self, params, rng):
        super()._gen_static_data(params, rng)
        self.wall_texs = [Texture.get(name, rng) for name in self.wall_tex_names]
        sizes = {(t.width, t.height) for t in self.wall_texs}
        if len(sizes) > 1:
            raise ValueError(f"per-wall textures must share one size, got {sorted(sizes)}")

        # Each wall quad is (bottom start, top start, top end, bottom end); its bottom midpoint
        # lies on the outline edge it was cut from.
        quads = self.wall_verts.reshape(-1, 4, 3)
        bottom_mid = (quads[:, 0, [0, 2]] + quads[:, 3, [0, 2]]) / 2
        corners = self.outline[:, [0, 2]]
        dist = _distance_to_segments(bottom_mid, corners, np.roll(corners, -1, axis=0))
        self.quad_wall = dist.argmin(axis=1)  # (Q,) wall index of each quad

    def _render(self):
        glColor3f(1, 1, 1)

        self.floor_tex.bind()
        glBegin(GL_POLYGON)
        glNormal3f(0, 1, 0)
        for texc, vert in zip(self.floor_texcs, self.floor_verts, strict=True):
            glTexCoord2f(*texc)
            glVertex3f(*vert)
        glEnd()

        if not self.no_ceiling:
            self.ceil_tex.bind()
            glBegin(GL_POLYGON)
            glNormal3f(0, -1, 0)
            for texc, vert in zip(self.ceil_texcs, self.ceil_verts, strict=True):
                glTexCoord2f(*texc)
                glVertex3f(*vert)
            glEnd()

        for wall, tex in enumerate(self.wall_texs):
            quads = np.flatnonzero(self.quad_wall == wall)
            vertex_ids = (quads[:, None] * 4 + np.arange(4)).ravel()
            if vertex_ids.size == 0:
                continue
            tex.bind()
            glBegin(GL_QUADS)
            for i in vertex_ids:
                glNormal3f(*self.wall_norms[i])
                glTexCoord2f(*self.wall_texcs[i])
                glVertex3f(*self.wall_verts[i])
            glEnd()
