"""Why a run learned or did not: its training curves, its agent's behaviour and its features.

    summary = training_summary(RunFiles(path).read_curve())     # curves -> start/min/max/end
    playback = play(agent, "MiniWorld-StarMazeArm-v0", episodes=10, seed=1000)
    share = clip_share(hsfa, playback.frames)                    # features at the clip bound

``experiments.diagnose`` prints these for a run; the curves are those ``experiments.train``
keeps in curve.json (:data:`agents.DIAGNOSTIC_TAGS`).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

__all__ = ["CURVES", "Playback", "clip_share", "play", "training_summary", "visited_cells"]

#: the curves a diagnosis shows, by curve.json name, with their titles
CURVES = {
    "train/entropy_loss": "policy entropy",
    "train/explained_variance": "explained variance",
    "train/value_loss": "value loss",
    "train/approx_kl": "approx KL",
    "train/clip_fraction": "clip fraction",
    "diagnostics/rewarded_episodes": "rewarded episodes",
    "diagnostics/clip_share": "features at the clip bound",
}


def training_summary(curve: dict[str, Any]) -> list[tuple[str, float, float, float, float]]:
    """(title, start, min, max, end) of each curve a run's curve.json keeps, in
    :data:`CURVES` order, then the action shares; the entropy is given as entropy (SB3
    logs its negative). Curves the run did not log are left out."""
    diagnostics = curve.get("diagnostics", {})
    names = [*CURVES, *sorted(n for n in diagnostics if n.startswith("diagnostics/action_"))]
    rows = []
    for name in names:
        if name not in diagnostics or not diagnostics[name]["values"]:
            continue
        values = np.asarray(diagnostics[name]["values"], dtype=np.float64)
        if name == "train/entropy_loss":
            values = -values
        title = CURVES.get(name) or f"share of action {name.rsplit('_', 1)[1]}"
        rows.append((title, values[0], values.min(), values.max(), values[-1]))
    return rows


@dataclass(frozen=True)
class Playback:
    """What an agent did over some episodes.

    Attributes:
        lengths: (E,) episode lengths.
        actions: (S,) the action of every step.
        positions: (S + E, 2) the (x, z) before every step and after each episode's last.
        episode: (S + E,) the episode each position belongs to.
        frames: (M, H, W, C) uint8, every ``keep_every``-th observation.
    """

    lengths: np.ndarray
    actions: np.ndarray
    positions: np.ndarray
    episode: np.ndarray
    frames: np.ndarray

    def action_shares(self, n_actions: int) -> np.ndarray:
        """(n_actions,) the share of steps that took each action."""
        return np.bincount(self.actions, minlength=n_actions) / max(1, len(self.actions))

    def blocked_share(self, forward: int = 2) -> float:
        """The share of forward steps that left the agent where it was (walking into a wall)."""
        before, after = self._step_pairs()
        moved = np.linalg.norm(after - before, axis=1) > 1e-6
        forward_steps = self.actions == forward
        return float((~moved & forward_steps).sum() / max(1, forward_steps.sum()))

    def _step_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        same = self.episode[1:] == self.episode[:-1]
        return self.positions[:-1][same], self.positions[1:][same]


def play(agent: Any, env_id: str, episodes: int, seed: int, keep_every: int = 5) -> Playback:
    """Run ``agent`` (SB3's ``predict`` on raw observations, through its algorithm's stepper:
    a recurrent policy's state goes from step to step) for ``episodes`` episodes of a fresh
    ``env_id``, sampling its actions as in training; episode i starts from
    ``reset(seed=seed + i)``."""
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids)
    from agents import algorithm_of

    stepper = algorithm_of(agent).stepper(agent, n_envs=1)

    env = gym.make(env_id)
    lengths, actions, positions, episode, frames = [], [], [], [], []
    try:
        for i in range(episodes):
            obs, info = env.reset(seed=seed + i)
            positions.append(info["pos"])
            episode.append(i)
            steps, done = 0, False
            while not done:
                if steps % keep_every == 0:
                    frames.append(obs)
                action = stepper.predict(obs[None], np.array([steps == 0]))[0]
                obs, _, terminated, truncated, info = env.step(int(action))
                actions.append(int(action))
                positions.append(info["pos"])
                episode.append(i)
                steps, done = steps + 1, terminated or truncated
            lengths.append(steps)
    finally:
        env.close()
    return Playback(
        np.asarray(lengths),
        np.asarray(actions, dtype=np.int64),
        np.asarray(positions),
        np.asarray(episode),
        np.stack(frames),
    )


def visited_cells(positions: np.ndarray, cell: float = 1.0, top: int = 5) -> list[tuple]:
    """The ``top`` most visited (x, z) cells of side ``cell``: ((x0, z0), share of positions)."""
    corners = np.floor(positions / cell).astype(np.int64)
    counts = Counter(map(tuple, corners))
    return [((x * cell, z * cell), n / len(positions)) for (x, z), n in counts.most_common(top)]


@torch.no_grad()
def clip_share(model: torch.nn.Module, frames: np.ndarray, batch: int = 256) -> np.ndarray:
    """(F,) the share of ``frames`` ((N, H, W, C) uint8) on which each output of a fitted
    hSFA sits at its clip bound."""
    at_bound = []
    for start in range(0, len(frames), batch):
        x = torch.from_numpy(frames[start : start + batch]).permute(0, 3, 1, 2)
        y = model(x)
        at_bound.append((y.abs() >= model.clip * (1 - 1e-6)).double().sum(0))
    return (torch.stack(at_bound).sum(0) / len(frames)).numpy()
