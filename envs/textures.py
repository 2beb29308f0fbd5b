"""Textures generated in code, and a fast path for Miniworld's own, in its texture cache.

Miniworld looks textures up by name in its package folder (``textures/NAME_1.png``). Rather than
shipping image files, :func:`register_texture` uploads an array to OpenGL and enters it in
Miniworld's cache under a name, after which rooms can use that name like a built-in one.

Miniworld converts every PNG to RGBA with pyglet's pure-Python pixel conversion, about a second
per 1024 x 1024 texture. :func:`preload_texture` decodes the same file with pyglet, converts it
with numpy and stores the identical OpenGL texture where ``Texture.get`` looks first.
"""

from __future__ import annotations

import os
from ctypes import POINTER, byref
from dataclasses import dataclass

import numpy as np
import pyglet
from miniworld.opengl import Texture
from miniworld.utils import get_file_path
from pyglet.gl import (
    GL_LINEAR,
    GL_LINEAR_MIPMAP_LINEAR,
    GL_RGB,
    GL_TEXTURE_2D,
    GL_TEXTURE_MAG_FILTER,
    GL_TEXTURE_MIN_FILTER,
    GL_UNPACK_ALIGNMENT,
    GL_UNSIGNED_BYTE,
    GLubyte,
    GLuint,
    glBindTexture,
    glGenerateMipmap,
    glGenTextures,
    glPixelStorei,
    glTexImage2D,
    glTexParameteri,
)


@dataclass(frozen=True)
class _GLTexture:
    """The fields of a pyglet texture that Miniworld's ``Texture`` uses."""

    id: int
    width: int
    height: int
    target: int = GL_TEXTURE_2D


def paper_texture(
    mean_rgb: tuple[int, int, int], seed: int, size: int = 128, noise_std: float = 10.0
) -> np.ndarray:
    """A near-uniform surface: a mean colour plus fixed-seed grey grain.

    Args:
        mean_rgb: the colour, 0-255 per channel.
        seed: seeds the grain, so the texture is the same on every machine.
        size: side length in texels (Miniworld maps 512 texels to one world unit).
        noise_std: standard deviation of the grain in grey levels.

    Returns:
        (size, size, 3) uint8 image whose channel means are ``mean_rgb`` within rounding.
    """
    rng = np.random.default_rng(seed)
    grain = rng.normal(0.0, noise_std, size=(size, size, 1))
    grain -= grain.mean()
    image = np.asarray(mean_rgb, dtype=np.float64) + grain
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def is_registered(name: str) -> bool:
    """Whether Miniworld's texture cache already knows ``name``."""
    return name in Texture.tex_paths


def register_texture(name: str, image: np.ndarray) -> None:
    """Upload ``image`` ((H, W, 3) uint8) and make ``Texture.get(name)`` return it.

    Needs a current OpenGL context (any Miniworld environment's, or its shadow window's);
    Miniworld's contexts share textures, so one upload serves every environment in the process.
    """
    key = f"<generated texture {name}>"
    Texture.tex_cache[key] = Texture(_upload(image), name)
    Texture.tex_paths[name] = [key]


def png_pixels(path: str) -> np.ndarray:
    """Decode a PNG with pyglet into an (H, W, 3) uint8 array, top row first."""
    data = pyglet.image.load(path).get_image_data()
    channels = {"L": 1, "LA": 2, "RGB": 3, "RGBA": 4}.get(data.format)
    if channels is None:  # unusual layout: let pyglet convert (slowly)
        raw, channels, pitch = data.get_data("RGB", data.width * 3), 3, data.width * 3
    else:
        raw, pitch = data.get_data(data.format, data.pitch), data.pitch
    rows = np.frombuffer(raw, np.uint8).reshape(data.height, abs(pitch))
    pixels = rows[:, : data.width * channels].reshape(data.height, data.width, channels)
    if pitch > 0:  # pyglet: a positive pitch lists the bottom row first
        pixels = pixels[::-1]
    rgb = pixels[..., :3] if channels >= 3 else np.repeat(pixels[..., :1], 3, axis=2)
    return np.ascontiguousarray(rgb)


def preload_texture(name: str) -> None:
    """Put Miniworld's built-in texture ``NAME_1.png`` into its cache, if not there yet.

    ``Texture.get(name)`` then returns it without reconverting. It also records the texture's
    variants (``NAME_1.png``, ``NAME_2.png``, ... as ``Texture.get`` finds them) in
    ``Texture.tex_paths``, which Miniworld reads but never fills, so that ``Texture.get``
    stops resolving up to ten file paths on every call: a third of each reset's time. Names
    that are generated (:func:`register_texture`) or have no such file are left alone.
    """
    if name in Texture.tex_paths:
        return
    paths = []
    for i in range(1, 10):
        path = get_file_path("textures", f"{name}_{i}", "png")
        if not os.path.exists(path):
            break
        paths.append(path)
    if not paths:
        return
    Texture.tex_paths[name] = paths
    if paths[0] not in Texture.tex_cache:
        Texture.tex_cache[paths[0]] = Texture(_upload(png_pixels(paths[0])), name)


def _upload(image: np.ndarray) -> _GLTexture:
    """Create a mipmapped, trilinear-filtered OpenGL texture from (H, W, 3) uint8 pixels."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"texture must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    height, width, _ = image.shape
    pixels = np.ascontiguousarray(image[::-1])  # OpenGL's first row is the bottom one

    tex_id = GLuint(0)
    glGenTextures(1, byref(tex_id))
    glBindTexture(GL_TEXTURE_2D, tex_id)
    glPixelStorei(GL_UNPACK_ALIGNMENT, 1)
    glTexImage2D(
        GL_TEXTURE_2D,
        0,
        GL_RGB,
        width,
        height,
        0,
        GL_RGB,
        GL_UNSIGNED_BYTE,
        pixels.ctypes.data_as(POINTER(GLubyte)),
    )
    glGenerateMipmap(GL_TEXTURE_2D)
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_LINEAR)
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_LINEAR_MIPMAP_LINEAR)
    glBindTexture(GL_TEXTURE_2D, 0)
    return _GLTexture(tex_id.value, width, height)
