"""Episode videos: the agent's view beside the top view, with its path, the box and the step.

    frames = record_episodes(agent, "MiniWorld-StarMazeArm-v0", seeds=[1000])
    write_video(frames, "episode.gif")

The episodes are those of :mod:`experiments.runs.episodes` for the same seeds (the same start
states and action draws), played in this process. Each frame shows the agent's 60 x 80 view,
enlarged, and the layout from above with the path so far, the agent as a triangle along its
heading and the step count. GIF and WebP are written by Pillow; MP4 needs ``imageio`` with
its ffmpeg plugin (``pip install 'imageio[ffmpeg]'``), which brings its own ffmpeg.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from PIL import Image, ImageDraw
from stable_baselines3.common.vec_env import VecEnv

from experiments.runs.episodes import episode_env, play_episodes
from torch_sfa.io import atomic_path

__all__ = ["FORMATS", "EpisodeRecorder", "check_video_format", "record_episodes", "write_video"]

#: the video formats :func:`write_video` writes, by suffix
FORMATS = (".gif", ".webp", ".mp4")
SCALE = 4  # the agent's view, enlarged
FPS = 15


class EpisodeRecorder(gym.Wrapper):
    """Keeps, for the first ``episodes`` episodes, each step's frame of the composed video
    (up to ``max_steps`` a episode); :attr:`frames` holds them, episode after episode."""

    def __init__(self, env: gym.Env, episodes: int, max_steps: int) -> None:
        super().__init__(env)
        self.episodes, self.max_steps = episodes, max_steps
        self.frames: list[Image.Image] = []
        self._episode, self._path, self._top = -1, [], None

    def reset(self, **kwargs: Any) -> Any:
        obs, info = self.env.reset(**kwargs)
        self._episode += 1
        if self._episode < self.episodes:
            from envs import top_view

            self._top = top_view(self.env, width=obs.shape[0] * SCALE, show_box=True)
            self._path = []
            self._record(obs, info)
        return obs, info

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._episode < self.episodes and len(self._path) <= self.max_steps:
            self._record(obs, info)
        return obs, reward, terminated, truncated, info

    def _record(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        self._path.append(np.asarray(info["pos"], dtype=np.float64))
        image, extent = self._top
        self.frames.append(compose(obs, image, extent, self._path, info["heading"]))


def compose(
    view: np.ndarray,
    top: np.ndarray,
    extent: tuple[float, float, float, float],
    path: Sequence[np.ndarray],
    heading: float,
) -> Image.Image:
    """One video frame: ``view`` (H, W, 3) uint8 enlarged, beside ``top`` (h, w, 3) with the
    ``path`` of (x, z) positions so far and the agent at its end, facing ``heading``."""
    h, w = view.shape[:2]
    left = Image.fromarray(view).resize((w * SCALE, h * SCALE), Image.NEAREST)
    right = Image.fromarray(top).copy()
    min_x, max_x, min_z, max_z = extent
    sx, sz = right.width / (max_x - min_x), right.height / (max_z - min_z)
    points = [((x - min_x) * sx, (max_z - z) * sz) for x, z in path]
    draw = ImageDraw.Draw(right)
    if len(points) > 1:
        draw.line(points, fill=(0, 40, 200), width=3)
    (cx, cy), r = points[-1], 9  # facing (cos h, -sin h) in (x, z): (cos h, sin h) in pixels
    tip = np.array([np.cos(heading), np.sin(heading)])
    side = np.array([-tip[1], tip[0]])
    corners = [
        (cx, cy) + r * tip,
        (cx, cy) - r * (tip + side) * 0.6,
        (cx, cy) - r * (tip - side) * 0.6,
    ]
    draw.polygon([tuple(c) for c in corners], fill=(255, 200, 0), outline=(0, 0, 0))
    frame = Image.new(
        "RGB", (left.width + right.width, max(left.height, right.height) + 16), "white"
    )
    frame.paste(left, (0, 16))
    frame.paste(right, (left.width, 16))
    ImageDraw.Draw(frame).text((4, 2), f"step {len(path) - 1}", fill=(0, 0, 0))
    return frame


def record_episodes(
    agent: Any,
    env_id: str,
    seeds: Sequence[int],
    wrap: Callable[[VecEnv], VecEnv] | None = None,
    deterministic: bool = False,
    max_steps: int = 500,
) -> list[Image.Image]:
    """The video frames of the episodes of ``seeds``, played one after another in this
    process (``wrap``: as in :func:`experiments.runs.episodes.episode_env`)."""
    record = lambda env: EpisodeRecorder(env, len(seeds), max_steps)  # noqa: E731
    env = episode_env(env_id, seeds, n_envs=1, workers=0, wrap=wrap, wrap_task=record)
    try:
        play_episodes(agent, env, seeds, deterministic)
        (frames,) = env.get_attr("frames")
    finally:
        env.close()
    return frames


def check_video_format(path: Path) -> None:
    """ValueError unless ``path``'s suffix is one of :data:`FORMATS` and, for MP4, imageio
    and its ffmpeg plugin are installed (checked before anything is played)."""
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise ValueError(f"cannot write a video to {path}: name a {', '.join(FORMATS)} file")
    if path.suffix.lower() == ".mp4":
        try:
            import imageio.v3  # noqa: F401
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise ValueError(
                f"writing {path} needs imageio's ffmpeg plugin: pip install "
                "'imageio[ffmpeg]', or write a .gif"
            ) from None


def write_video(frames: Sequence[Image.Image], path: Path, fps: int = FPS) -> Path:
    """Write ``frames`` to ``path`` (its suffix: one of :data:`FORMATS`), atomically."""
    path = Path(path)
    check_video_format(path)
    suffix = path.suffix.lower()
    if not frames:
        raise ValueError(f"no frames to write to {path}")
    with atomic_path(path) as tmp:
        if suffix == ".mp4":
            import imageio.v3 as iio

            iio.imwrite(tmp, np.stack([np.asarray(f) for f in frames]), fps=fps)
        else:  # GIF: 64 colours a frame keep the textured views small enough
            images = [f.quantize(64) for f in frames] if suffix == ".gif" else list(frames)
            images[0].save(tmp, format=suffix[1:].upper(), save_all=True, append_images=images[1:],
                           duration=round(1000 / fps), loop=0, quality=70)  # fmt: skip
    return path
