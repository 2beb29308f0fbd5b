"""experiments.reporting.video: episode videos of the evaluation's episodes."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from stable_baselines3 import PPO

from experiments.reporting import video
from experiments.runs.episodes import episode_env, play_episodes

ENV = "MiniWorld-StarMazeArm-v0"


@pytest.fixture(scope="module")
def agent():
    env = episode_env(ENV, [0], n_envs=1, workers=0)
    yield PPO("MlpPolicy", env, seed=0, device="cpu")
    env.close()


def test_a_frame_shows_the_view_enlarged_beside_the_top_view_and_the_agent():
    view = np.full((60, 80, 3), 10, np.uint8)
    top = np.full((100, 120, 3), 255, np.uint8)
    path = [np.array([0.0, 0.0]), np.array([5.0, 5.0])]
    frame = video.compose(view, top, (0.0, 10.0, 0.0, 10.0), path, heading=0.0)
    assert frame.size == (80 * video.SCALE + 120, 60 * video.SCALE + 16)
    assert frame.getpixel((10, 30)) == (10, 10, 10)  # the agent's view
    # the agent at (5, 5): the middle of the top view, drawn in yellow
    assert frame.getpixel((80 * video.SCALE + 60 + 2, 16 + 50)) == (255, 200, 0)


def test_recorded_episodes_are_the_evaluation_s_episodes(agent, tmp_path):
    seeds = [7]
    env = episode_env(ENV, seeds, n_envs=1, workers=0)
    (length,) = play_episodes(agent, env, seeds).lengths
    env.close()
    frames = video.record_episodes(agent, ENV, seeds)
    assert len(frames) == length + 1  # the reset's frame and one a step
    assert len(video.record_episodes(agent, ENV, seeds, max_steps=20)) == 21
    path = video.write_video(frames[:5], tmp_path / "e.gif")
    with Image.open(path) as saved:
        assert saved.n_frames == 5 and saved.size == frames[0].size


def test_unknown_formats_and_missing_encoders_are_named(tmp_path, monkeypatch):
    frame = Image.new("RGB", (8, 8))
    with pytest.raises(ValueError, match="name a .gif, .webp, .mp4 file"):
        video.write_video([frame], tmp_path / "e.avi")
    with pytest.raises(ValueError, match="no frames"):
        video.write_video([], tmp_path / "e.gif")
    monkeypatch.setitem(__import__("sys").modules, "imageio", None)  # as if not installed
    with pytest.raises(ValueError, match=r"pip install 'imageio\[ffmpeg\]'"):
        video.write_video([frame], tmp_path / "e.mp4")
    assert not list(tmp_path.iterdir())  # nothing half-written
