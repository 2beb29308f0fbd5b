"""Fixtures shared by the agent, training and study tests: random-walk frames, a small hSFA
and an image PCA fitted on them."""

from __future__ import annotations

import os

import numpy as np
import pytest

from envs.walk import collect
from torch_sfa import HSFA, LayerConfig

ENV = "MiniWorld-StarMazeArm-v0"


@pytest.fixture(scope="session", autouse=True)
def _sb3_default_logs(tmp_path_factory) -> None:
    """SB3's ``learn`` without a logger of its own makes an empty /tmp/SB3-<time> folder per
    call; the tests' go into pytest's temporary folder (their subprocesses inherit it)."""
    os.environ["SB3_LOGDIR"] = str(tmp_path_factory.mktemp("sb3_logs"))


@pytest.fixture(scope="session")
def frames() -> tuple[np.ndarray, np.ndarray]:
    """1000 random-policy frames (T, 60, 80, 3) uint8 of the test env, and episode starts."""
    data, _ = collect(ENV, 1000, seed=0, progress=False)
    return data["observations"], data["episode_starts"]


@pytest.fixture(scope="session")
def hsfa_file(frames, tmp_path_factory):
    """A small three-layer hSFA with 32 features, fitted in seconds.

    Small patches keep it from overfitting 1000 frames, so that its features on new frames
    are mostly inside the clipping range: equality tests then compare informative numbers.
    """
    layers = [
        LayerConfig(8, field=(5, 5), stride=(5, 5)),
        LayerConfig(8, field=(4, 4), stride=(4, 4)),
        LayerConfig(32),
    ]
    path = tmp_path_factory.mktemp("models") / "hsfa.pt"
    HSFA((3, 60, 80), layers).fit(*frames, progress=False).save(path)
    return path


@pytest.fixture(scope="session")
def pca_file(frames, tmp_path_factory):
    """An image PCA with the default components, fitted on ``frames``."""
    from agents import ImagePCA

    path = tmp_path_factory.mktemp("models") / "pca.pt"
    ImagePCA((3, 60, 80)).fit(frames[0]).save(path)
    return path
