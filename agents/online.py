"""hSFA learnt online: slow features fitted, and refitted, on the agent's own frames.

The paper fits hSFA on 80,000 frames of a random walk collected before training. Here
:class:`OnlineHSFAVecEnv` needs no dataset: every frame the agent sees goes into a
:class:`torch_sfa.VideoWindow`, and at the steps of ``refit_at`` (by default once, after
80,000 steps) an hSFA is fitted on the window in closed form. Until the first fit the
features are zeros, so the new policy acts as a random walk, which is what the paper's data
collection does: the default explores for as many steps as the paper's dataset has frames.
Where there are several fits, a refit's features are rotated onto the previous ones
(orthogonal Procrustes on the latest frames), so the policy keeps the input it learnt on;
see docs/agents.md for the options that were measured.

    env = OnlineHSFAVecEnv(make_vec_env(...))
    PPO("MlpPolicy", env).learn(300_000, callback=OnlineHSFALogger())
"""

from __future__ import annotations

import json
import time
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from torch_sfa import HSFA, VideoWindow, orthogonal_alignment
from torch_sfa.io import atomic_path, file_sha256

from .extractors import HSFAExtractor

__all__ = [
    "DEFAULT_REFITS",
    "DEFAULT_WINDOW",
    "OnlineHSFALogger",
    "OnlineHSFAVecEnv",
    "find_online",
    "saved_online_hsfa",
    "OnlineStateFiles",
]

#: environment steps after which the hSFA is (re)fitted: once, on a random walk as long as
#: the paper's dataset (refits at growing intervals learnt nothing while they went on)
DEFAULT_REFITS = (80_000,)
#: frames the window keeps: the paper's random-walk dataset size
DEFAULT_WINDOW = 80_000
#: recent frames on which a refit is aligned with the previous features
ALIGN_FRAMES = 4_096


def _input_shape(space: spaces.Space) -> tuple[int, int, int]:
    """(C, H, W) of an image space in either layout (channels: 1 or 3)."""
    if not isinstance(space, spaces.Box) or len(space.shape) != 3:
        raise ValueError(f"online hSFA needs image observations (a 3-d Box), got {space}")
    h, w, c = space.shape
    return (c, h, w) if c in (1, 3) else tuple(space.shape)


@dataclass(frozen=True)
class OnlineStateFiles:
    """Where :meth:`OnlineHSFAVecEnv.save_state` keeps the online state in a folder (a run
    folder's :attr:`experiments.runs.files.RunFiles.online`)."""

    folder: Path

    @property
    def meta(self) -> Path:
        """online.json: the step, the fits so far and the SHA-256 of the network; written
        last, naming what the other files hold."""
        return self.folder / "online.json"

    @property
    def network(self) -> Path:
        """online_hsfa.pt: the current hSFA (none before the first fit)."""
        return self.folder / "online_hsfa.pt"

    @property
    def window(self) -> Path:
        """online_window.npz: the frame window, while fits remain."""
        return self.folder / "online_window.npz"


class OnlineHSFAVecEnv(VecEnvWrapper):
    """Image observations -> slow features of an hSFA fitted on the frames seen so far.

    Refits happen inside :meth:`step_wait` once the steps seen reach the next of ``refit_at``;
    the observations it returns then come from the new model (terminal observations of that
    step from the old one).

    Args:
        venv: a VecEnv with raw image observations (uint8 pixels, either layout).
        refit_at: ascending environment steps (frames of all environments together) at
            which to fit; after the last, the window is freed.
        window: frames kept for the fits, the latest of each environment.
        align: rotate each refit's features onto the previous model's.
        architecture: builds the unfitted network for (C, H, W) input (default
            :meth:`torch_sfa.HSFA.paper`).
        device: where the hSFA runs.
        fit_threads: torch CPU threads for the fits (default: as many as the process has);
            the environments wait while the hSFA is fitted, so the cores their workers
            use are free.

    Observations: (n_envs, n_features) float32; zeros before the first fit.
    """

    def __init__(
        self,
        venv: VecEnv,
        refit_at: Sequence[int] = DEFAULT_REFITS,
        window: int = DEFAULT_WINDOW,
        align: bool = True,
        architecture: Callable[[tuple[int, int, int]], HSFA] = HSFA.paper,
        device: torch.device | str = "cpu",
        fit_threads: int | None = None,
    ) -> None:
        refit_at = [int(s) for s in refit_at]
        if fit_threads is not None and fit_threads < 1:
            raise ValueError(f"fit_threads must be at least 1, got {fit_threads}")
        self.fit_threads = fit_threads
        if not refit_at or refit_at[0] < 1 or any(np.diff(refit_at) <= 0):
            raise ValueError(
                f"refit_at must be ascending positive step counts, got {refit_at}; e.g. "
                "(20000, 40000, 80000)"
            )
        self.input_shape = _input_shape(venv.observation_space)
        self.architecture, self.device = architecture, torch.device(device)
        template = architecture(self.input_shape)  # for its frame need and feature count
        self.min_frames = template.min_frames()
        if refit_at[0] < self.min_frames:
            raise ValueError(
                f"the first fit at step {refit_at[0]} comes before the {self.min_frames} frames "
                "the hSFA needs; refit later"
            )
        self.refit_at, self.align = refit_at, align
        self.window: VideoWindow | None = VideoWindow(window, venv.num_envs)
        if self.window.length * venv.num_envs < self.min_frames:
            raise ValueError(
                f"a window of {window} frames ({self.window.length} per environment) is "
                f"fewer than the {self.min_frames} frames the hSFA needs; keep more frames"
            )
        self.extractor: HSFAExtractor | None = None
        self.steps = 0  # environment steps seen (all environments)
        self.refits: list[dict[str, float | None]] = []  # one record per fit
        self._slowness = _RunningSlowness()
        space = spaces.Box(-np.inf, np.inf, (template.out_features,), np.float32)
        super().__init__(venv, observation_space=space)

    @property
    def hsfa(self) -> HSFA | None:
        """The current network (None before the first fit)."""
        return None if self.extractor is None else self.extractor.model

    def features(self, obs: np.ndarray) -> np.ndarray:
        """(n, *image shape) raw observations -> (n, n_features) float32 (zeros unfitted)."""
        if self.extractor is None:
            return np.zeros((len(obs), self.observation_space.shape[0]), np.float32)
        with torch.no_grad():
            return self.extractor(torch.as_tensor(obs, device=self.device)).cpu().numpy()

    def reset(self) -> VecEnvObs:
        obs = self.venv.reset()
        return self._observe(obs, np.ones(self.num_envs, dtype=bool))

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        for info in infos:
            if "terminal_observation" in info:
                info["terminal_observation"] = self.features(info["terminal_observation"][None])[0]
        self.steps += self.num_envs
        return self._observe(obs, dones), rewards, dones, infos

    def _observe(self, obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        if self.window is not None:
            self.window.add(obs, starts)
            if self.steps >= self.refit_at[len(self.refits)]:
                self.refit()
                self._slowness.previous = None  # no difference across a refit
        features = self.features(obs)
        self._slowness.add(features, starts, fitted=self.extractor is not None)
        return features

    def refit(self) -> dict[str, float | None]:
        """Fit a fresh hSFA on the window now (aligned with the current one); its record."""
        if self.window is None or len(self.window) < self.min_frames:
            raise RuntimeError(
                f"the window holds {0 if self.window is None else len(self.window)} frames, the "
                f"hSFA needs {self.min_frames}"
            )
        began = time.perf_counter()
        network = self.architecture(self.input_shape).to(self.device)
        threads = torch.get_num_threads()
        torch.set_num_threads(self.fit_threads or threads)
        try:
            network.fit(self.window, progress=False)
        finally:
            torch.set_num_threads(threads)
        record: dict[str, float | None] = {
            "step": self.steps, "frames": len(self.window), "residual": None
        }  # fmt: skip
        new = HSFAExtractor(self.venv.observation_space, network, normalized_image=True)
        new = new.to(self.device)
        if self.align and self.extractor is not None:
            recent = self.window.latest(ALIGN_FRAMES)
            with torch.no_grad():
                x = torch.as_tensor(recent, device=self.device)
                old_y, new_y = self.extractor(x), new(x)
            rotation = orthogonal_alignment(new_y, old_y)
            new.model.rotate_outputs_(rotation)
            record["residual"] = float(
                (new_y @ rotation - old_y).pow(2).mean() / old_y.var(0).mean().clamp_min(1e-12)
            )
        self.extractor = new
        record["seconds"] = time.perf_counter() - began
        record["delta_mean"] = float(new.model.delta_values.mean())
        self.refits.append(record)
        if len(self.refits) == len(self.refit_at):
            self.window = None  # no more fits: free the frames
        return record

    def pop_slowness(self) -> float | None:
        """Mean over features of <(dy/dt)^2> / Var(y) of the features given out since the last
        call (no difference across episode starts or refits); None if there were none."""
        return self._slowness.pop()

    # ---- checkpoints -------------------------------------------------------------------------
    def save_state(self, folder: Path) -> None:
        """Write the online state (network, window while fits remain, counters) into
        ``folder``, each file atomically; :meth:`load_state` continues from it."""
        files = OnlineStateFiles(folder)
        folder.mkdir(parents=True, exist_ok=True)
        if self.window is None:  # no fits left: a saved window is stale
            files.window.unlink(missing_ok=True)
        else:
            state = {**self.window.state(), "steps": self.steps}
            with atomic_path(files.window) as tmp, open(tmp, "wb") as f:
                arrays = {k: v for k, v in state.items() if v is not None}
                np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()})
        if self.hsfa is not None:
            self.hsfa.save(files.network)
        # written last, naming what the files before it hold: load_state checks they match
        meta = {
            "hsfa_sha256": None if self.hsfa is None else file_sha256(files.network),
            "steps": self.steps,
            "refit_at": self.refit_at,
            "align": self.align,
            "refits": self.refits,
            "window": self.window is not None,
        }
        with atomic_path(files.meta) as tmp:
            tmp.write_text(json.dumps(meta, indent=2) + "\n")

    def load_state(self, folder: Path) -> None:
        """Continue from what :meth:`save_state` wrote into ``folder``; ValueError, naming
        the file, if a file is missing, damaged, or from another save than online.json."""
        files = OnlineStateFiles(folder)
        meta_path = files.meta
        try:
            meta = json.loads(meta_path.read_text())
            steps, refits, keeps_window = int(meta["steps"]), list(meta["refits"]), meta["window"]
            saved_plan = (list(meta["refit_at"]), meta["align"])
            if refits:
                hsfa_path = files.network
                if file_sha256(hsfa_path) != meta["hsfa_sha256"]:
                    raise ValueError(f"{hsfa_path} is not the hSFA that online.json names")
                network = HSFA.load(hsfa_path, map_location=self.device)
            window = None
            if keeps_window:
                with np.load(files.window) as saved:
                    state = {k: saved[k] for k in saved.files}
                if int(state.pop("steps")) != steps:
                    raise ValueError(f"{files.window} is from another step")
                state.setdefault("frames", None)
                window = VideoWindow.from_state(state)
        except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as err:
            raise ValueError(
                f"the online hSFA's state in {folder} cannot be restored ({err}); the run "
                "was stopped while saving it, or its files were changed: start the run afresh"
            ) from None
        if saved_plan != (list(self.refit_at), self.align):
            raise ValueError(
                f"{meta_path} is from a run with refits at {saved_plan[0]} and "
                f"align={saved_plan[1]}, not {list(self.refit_at)} and align={self.align}; "
                "continue it with its own settings"
            )
        self.steps, self.refits, self.window = steps, refits, window
        if refits:
            self.extractor = HSFAExtractor(
                self.venv.observation_space, network, normalized_image=True
            ).to(self.device)


def saved_online_hsfa(folder: Path, steps: int) -> Path:
    """The hSFA file that :meth:`OnlineHSFAVecEnv.save_state` wrote into ``folder`` beside
    a checkpoint of step ``steps``; ValueError, naming the problem, if it is from another
    step, was changed, or the checkpoint is from before the first fit."""
    files = OnlineStateFiles(folder)
    meta_path = files.meta
    try:
        meta = json.loads(meta_path.read_text())
        saved_steps, digest = int(meta["steps"]), meta["hsfa_sha256"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ValueError(f"{meta_path} cannot be read ({err}); use the run's model.zip") from None
    if saved_steps != steps:
        raise ValueError(
            f"the online hSFA in {folder} is from step {saved_steps:,}, the checkpoint from "
            f"step {steps:,}; use the run's model.zip, which carries its own hSFA"
        )
    if digest is None:
        raise ValueError(
            f"the checkpoint in {folder} is from before the online hSFA's first fit (its policy "
            "saw zeros): train the run further"
        )
    path = files.network
    if not path.is_file() or file_sha256(path) != digest:
        raise ValueError(f"{path} is missing or not the hSFA that {meta_path} names")
    return path


class _RunningSlowness:
    """Sums for the slowness of a stream of (n_envs, F) feature vectors."""

    def __init__(self) -> None:
        self.previous: np.ndarray | None = None
        self._reset()

    def _reset(self) -> None:
        self.n = self.n_diff = 0
        self.total = self.squares = self.diff_squares = 0.0

    def add(self, features: np.ndarray, starts: np.ndarray, fitted: bool) -> None:
        if not fitted:
            self.previous = None
            return
        f = features.astype(np.float64)
        self.n += len(f)
        self.total = self.total + f.sum(0)
        self.squares = self.squares + (f**2).sum(0)
        if self.previous is not None:
            keep = ~np.asarray(starts, dtype=bool)
            self.n_diff += int(keep.sum())
            self.diff_squares = self.diff_squares + ((f - self.previous)[keep] ** 2).sum(0)
        self.previous = f

    def pop(self) -> float | None:
        if self.n < 2 or self.n_diff == 0:
            return None
        var = self.squares / self.n - (self.total / self.n) ** 2
        value = float(np.mean(self.diff_squares / self.n_diff / np.maximum(var, 1e-12)))
        self._reset()
        return value


def find_online(env: VecEnv) -> OnlineHSFAVecEnv | None:
    """The :class:`OnlineHSFAVecEnv` in a stack of VecEnv wrappers, or None."""
    while env is not None:
        if isinstance(env, OnlineHSFAVecEnv):
            return env
        env = getattr(env, "venv", None)
    return None


class OnlineHSFALogger(BaseCallback):
    """TensorBoard: ``online/refits`` (fits so far) and ``online/slowness`` (of the features
    the policy saw) every rollout; ``online/refit_seconds``, ``online/fit_delta_mean`` and
    ``online/alignment_residual`` (the part of the old features a rotation of the new ones
    misses, relative to their variance) at each fit."""

    def _on_training_start(self) -> None:
        self.online = find_online(self.training_env)
        if self.online is None:
            raise ValueError("OnlineHSFALogger needs a training env with an OnlineHSFAVecEnv")
        self.logged = len(self.online.refits)

    def _on_rollout_end(self) -> None:
        online = self.online
        for record in online.refits[self.logged :]:
            self.logger.record("online/refit_seconds", record["seconds"])
            self.logger.record("online/fit_delta_mean", record["delta_mean"])
            if record["residual"] is not None:
                self.logger.record("online/alignment_residual", record["residual"])
        self.logged = len(online.refits)
        self.logger.record("online/refits", len(online.refits))
        slowness = online.pop_slowness()
        if slowness is not None:
            self.logger.record("online/slowness", slowness)

    def _on_step(self) -> bool:
        return True
