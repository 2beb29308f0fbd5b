"""A leaner offscreen frame buffer for first-person observations.

Miniworld renders each observation into a multisampled 32-bit-float colour texture, blits colour
and depth into a second float buffer and reads that back. With Mesa's software rasteriser the
float formats and the depth blit cost about a fifth of the frame time. :class:`ColorFrameBuffer`
keeps the same interface (``bind``, ``resolve``, ``get_depth_map``, ``width``, ``height``) with
8-bit colour renderbuffers and resolves depth only when a depth map is asked for. Images differ
from Miniworld's by at most one grey level (rounding of the multisample average).
"""

from __future__ import annotations

from ctypes import POINTER, byref

import numpy as np
from pyglet.gl import (
    GL_COLOR_ATTACHMENT0,
    GL_COLOR_BUFFER_BIT,
    GL_DEPTH_ATTACHMENT,
    GL_DEPTH_BUFFER_BIT,
    GL_DEPTH_COMPONENT,
    GL_DEPTH_COMPONENT16,
    GL_DRAW_FRAMEBUFFER,
    GL_FRAMEBUFFER,
    GL_FRAMEBUFFER_COMPLETE,
    GL_MAX_SAMPLES,
    GL_MULTISAMPLE,
    GL_NEAREST,
    GL_PACK_ALIGNMENT,
    GL_READ_FRAMEBUFFER,
    GL_RENDERBUFFER,
    GL_RGB,
    GL_RGBA8,
    GL_UNSIGNED_BYTE,
    GL_UNSIGNED_SHORT,
    GLint,
    GLubyte,
    GLuint,
    GLushort,
    glBindFramebuffer,
    glBindRenderbuffer,
    glBlitFramebuffer,
    glCheckFramebufferStatus,
    glDeleteFramebuffers,
    glDeleteRenderbuffers,
    glEnable,
    glFramebufferRenderbuffer,
    glGenFramebuffers,
    glGenRenderbuffers,
    glGetIntegerv,
    glPixelStorei,
    glReadPixels,
    glRenderbufferStorage,
    glRenderbufferStorageMultisample,
    glViewport,
)


def _renderbuffer(fmt: int, width: int, height: int, samples: int) -> GLuint:
    """Allocate a renderbuffer; ``samples == 0`` means not multisampled."""
    rb = GLuint(0)
    glGenRenderbuffers(1, byref(rb))
    glBindRenderbuffer(GL_RENDERBUFFER, rb)
    if samples:
        glRenderbufferStorageMultisample(GL_RENDERBUFFER, samples, fmt, width, height)
    else:
        glRenderbufferStorage(GL_RENDERBUFFER, fmt, width, height)
    return rb


def _framebuffer(color: GLuint, depth: GLuint) -> GLuint:
    fbo = GLuint(0)
    glGenFramebuffers(1, byref(fbo))
    glBindFramebuffer(GL_FRAMEBUFFER, fbo)
    glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_RENDERBUFFER, color)
    glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_DEPTH_ATTACHMENT, GL_RENDERBUFFER, depth)
    status = glCheckFramebufferStatus(GL_FRAMEBUFFER)
    if status != GL_FRAMEBUFFER_COMPLETE:
        raise RuntimeError(f"OpenGL frame buffer incomplete (status 0x{status:x})")
    return fbo


class ColorFrameBuffer:
    """Multisampled RGBA8 render target whose ``resolve()`` returns an (H, W, 3) uint8 image.

    Args:
        width, height: image size in pixels.
        num_samples: multisampling level, clamped to what the OpenGL driver supports
            (Miniworld asks for 8; Mesa's software rasteriser offers 4).
    """

    def __init__(self, width: int, height: int, num_samples: int = 8):
        max_samples = GLint(0)
        glGetIntegerv(GL_MAX_SAMPLES, byref(max_samples))
        self.width = width
        self.height = height
        self.num_samples = max(1, min(num_samples, max_samples.value))

        self._renderbuffers = [
            _renderbuffer(GL_RGBA8, width, height, self.num_samples),
            _renderbuffer(GL_DEPTH_COMPONENT16, width, height, self.num_samples),
            _renderbuffer(GL_RGBA8, width, height, 0),
            _renderbuffer(GL_DEPTH_COMPONENT16, width, height, 0),
        ]
        self.multi_fbo = _framebuffer(*self._renderbuffers[:2])
        self.final_fbo = _framebuffer(*self._renderbuffers[2:])
        glBindFramebuffer(GL_FRAMEBUFFER, 0)

        # glReadPixels writes bottom row first into this buffer; resolve() flips a copy.
        self._pixels = np.zeros((height, width, 3), dtype=np.uint8)
        self._pixels_ptr = self._pixels.ctypes.data_as(POINTER(GLubyte))

    def delete(self) -> None:
        """Free the OpenGL objects (the buffer is unusable afterwards)."""
        for fbo in (self.multi_fbo, self.final_fbo):
            glDeleteFramebuffers(1, byref(fbo))
        for rb in self._renderbuffers:
            glDeleteRenderbuffers(1, byref(rb))
        self._renderbuffers = []

    def bind(self) -> None:
        """Make this the render target."""
        glEnable(GL_MULTISAMPLE)
        glBindFramebuffer(GL_FRAMEBUFFER, self.multi_fbo)
        glViewport(0, 0, self.width, self.height)

    def _blit(self, mask: int) -> None:
        glBindFramebuffer(GL_READ_FRAMEBUFFER, self.multi_fbo)
        glBindFramebuffer(GL_DRAW_FRAMEBUFFER, self.final_fbo)
        w, h = self.width, self.height
        glBlitFramebuffer(0, 0, w, h, 0, 0, w, h, mask, GL_NEAREST)
        glBindFramebuffer(GL_FRAMEBUFFER, self.final_fbo)
        glPixelStorei(GL_PACK_ALIGNMENT, 1)

    def resolve(self) -> np.ndarray:
        """Average the samples and return a fresh (H, W, 3) uint8 image, top row first."""
        self._blit(GL_COLOR_BUFFER_BIT)
        glReadPixels(0, 0, self.width, self.height, GL_RGB, GL_UNSIGNED_BYTE, self._pixels_ptr)
        glBindFramebuffer(GL_FRAMEBUFFER, 0)
        return self._pixels[::-1].copy()

    def get_depth_map(self, z_near: float = 0.04, z_far: float = 1.0) -> np.ndarray:
        """Distances from the camera plane, (H, W, 1) float32, of the last rendered frame."""
        self._blit(GL_DEPTH_BUFFER_BIT)
        depth = np.zeros((self.height, self.width, 1), dtype=np.uint16)
        glReadPixels(
            0,
            0,
            self.width,
            self.height,
            GL_DEPTH_COMPONENT,
            GL_UNSIGNED_SHORT,
            depth.ctypes.data_as(POINTER(GLushort)),
        )
        glBindFramebuffer(GL_FRAMEBUFFER, 0)
        # Window depth in [0, 1] -> normalised device z -> eye-space distance (perspective).
        ndc_z = depth[::-1].astype(np.float32) / 65535 * 2.0 - 1.0
        dist = 2.0 * z_far * z_near / ((z_far + z_near) - ndc_z * (z_far - z_near))
        return np.ascontiguousarray(dist, dtype=np.float32)
