"""Fine-tuning a fitted hSFA end to end by gradient on a whitened slowness objective.

The greedy closed-form fit makes each layer's outputs the slowest given the frozen layers
below. Here all layers move together: random one-step transitions ``(x_t, x_t+1)`` of the
training video go through the whole network, and the loss is the mean delta value of the
outputs after whitening them on the batch, ``trace(C^-1 C_dot) / F`` (:func:`paired_slowness`).
That is SFA's objective itself, invariant to any linear map of the outputs, so the gradient
only changes what the network can express and never fights the whitening. A held-out tail of
the video is scored the same way (over all its transitions) every ``eval_every`` steps; the
best weights are kept and training stops once they stop improving. Finally the outputs are
whitened and ordered by slowness again by a linear SFA of the outputs themselves on the
training part, folded into the top SFA (:func:`rewhiten_top`), which keeps what fine-tuning
gained. (Refitting the top SFA from its expansion instead, ``refit="sfa"``, picks directions
that are slowest on the training frames alone; on small data it undoes most of the gain.)
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor
from tqdm.auto import tqdm

from .checks import check_count, check_non_negative, episode_start_mask
from .frames import to_network_input, video_frames
from .sfa import NotFittedError, SlowFeatureAnalysis
from .statistics import SlownessStatistics

if TYPE_CHECKING:
    from .hsfa import HSFA

__all__ = [
    "FinetuneResult",
    "finetune",
    "held_out_start",
    "paired_slowness",
    "whitened_slowness",
]


#: the share of frames at the end that :func:`finetune` holds out by default
HELD_OUT = 0.1


def held_out_start(n_frames: int, held_out: float = HELD_OUT) -> int:
    """The first held-out frame of :func:`finetune`: the last ``held_out`` of ``n_frames``.

    The closed-form fit that fine-tuning starts from should end before it (``fit_hsfa
    --finetune`` fits on ``frames[:held_out_start(len(frames))]``): a fit that saw the held-out
    frames scores better on them than on new ones, so early stopping would stop at once.
    """
    return n_frames - int(round(n_frames * held_out))


def check_split(model: HSFA, n_frames: int, held_out: float = HELD_OUT) -> int:
    """The first held-out frame, after checking that both parts of ``n_frames`` are large
    enough to fit and to score ``model`` (ValueError naming the fix otherwise)."""
    check_non_negative(held_out, "held_out", positive=True)
    if held_out >= 1:
        raise ValueError(f"held_out is a fraction of the frames, below 1; got {held_out}")
    cut = held_out_start(n_frames, held_out)
    need = max(model.min_frames(), 4 * model.out_features)
    if cut < need or n_frames - cut < need:
        at_least = math.ceil(need / min(held_out, 1 - held_out))
        share = math.ceil(100 * need / n_frames) / 100
        fix = f"use at least {at_least:,} frames"
        if 2 * need <= n_frames and share != held_out:
            fix += f", or hold out {share:.0%} of them"
        raise ValueError(
            f"too few frames for a held-out split: got {n_frames:,}, {held_out:.0%} held out; "
            f"both parts need at least {need:,} frames: {fix}"
        )
    return cut


def _float_outputs(y: Any, name: str) -> Tensor:
    """``y`` as a float tensor (numpy arrays and lists are taken as they are)."""
    try:
        y = torch.as_tensor(y)
    except (TypeError, ValueError, RuntimeError):
        raise TypeError(f"{name} must be a float tensor or array, got {type(y).__name__}") from None
    if not y.is_floating_point():
        raise TypeError(f"{name} must hold floats, got {y.dtype}")
    return y


def paired_slowness(y0: Tensor, y1: Tensor, ridge: float = 1e-6) -> Tensor:
    """Mean delta value of whitened outputs from B transition pairs: ``trace(C^-1 C_dot) / F``.

    ``C`` is the covariance of the 2B outputs, ``C_dot`` the mean of ``(y1 - y0)(y1 - y0)^T``;
    ``ridge`` times the mean variance is added to ``C``'s diagonal so that it stays invertible.
    Differentiable; invariant to any invertible linear map of the outputs.

    Shape:
        y0, y1: (B, F) outputs at times t and t + 1 -> scalar.
    """
    y0, y1 = _float_outputs(y0, "y0"), _float_outputs(y1, "y1")
    if y0.ndim != 2 or y0.shape != y1.shape:
        raise ValueError(
            f"y0 and y1 must be (B, F) outputs of the same B transition pairs, got shapes "
            f"{tuple(y0.shape)} and {tuple(y1.shape)}: pair each frame with its successor"
        )
    both = torch.cat([y0, y1]).double()
    centred = both - both.mean(0)
    cov = centred.T @ centred / len(both)
    eye = torch.eye(len(cov), dtype=cov.dtype, device=cov.device)
    cov = cov + ridge * cov.diagonal().mean() * eye
    d = (y1 - y0).double()
    diff_cov = d.T @ d / len(d)
    return torch.linalg.solve(cov, diff_cov).diagonal().sum() / y0.shape[1]


def whitened_slowness(y: Tensor, episode_starts: Tensor | None = None) -> float:
    """``trace(C^-1 C_dot) / F`` of (T, F) outputs: their mean delta value once whitened.

    The measure of a set of features that does not depend on their scale, order or mixing;
    differences ending at an episode start are left out.
    """
    y = _float_outputs(y, "y")
    if y.ndim != 2:
        raise ValueError(f"y must be (T, F) outputs, got shape {tuple(y.shape)}")
    n, f = y.shape
    if n <= 2 * f:
        raise ValueError(
            f"{n} frames are too few to whiten {f} features (more than {2 * f} are needed); "
            "score them on more frames"
        )
    stats = SlownessStatistics(f)
    stats.update(y.double(), episode_starts)
    cov, diff_cov = stats.covariance, stats.difference_covariance
    evals, evecs = torch.linalg.eigh(cov)
    floor = 1e-10 * float(evals[-1])
    if not float(evals[0]) > floor:
        rank = int((evals > floor).sum())
        raise ValueError(
            f"the {f} features span only {rank} directions, so their whitened slowness is "
            "undefined: drop the redundant (constant or collinear) features"
        )
    white = evecs / evals.sqrt()
    return float((white.T @ diff_cov @ white).diagonal().sum() / f)


@dataclass
class FinetuneResult:
    """What :func:`finetune` did, also kept as ``model.finetune_result``.

    Attributes:
        steps: gradient steps taken.
        seconds: wall time of the training loop (the final refit excluded).
        held_out_before, held_out_best: held-out whitened slowness before and at the best
            evaluation (the weights kept).
        best_step: the step of the weights kept (0: none improved on the fit).
        history: ``(step, held-out slowness)`` of every evaluation.
        stopped: why training ended ("patience", "max_steps", "max_seconds").
        held_out_refit: held-out whitened slowness after the outputs were whitened again
            (None without it).
    """

    steps: int = 0
    seconds: float = 0.0
    held_out_before: float = math.nan
    held_out_best: float = math.nan
    best_step: int = 0
    history: list[tuple[int, float]] = field(default_factory=list)
    stopped: str = ""
    held_out_refit: float | None = None

    def summary(self) -> str:
        """One line: steps, time, and the held-out slowness before, at best and after refit."""
        change = self.held_out_best / self.held_out_before - 1
        line = (
            f"fine-tuned {self.steps} steps in {self.seconds:.0f} s (stopped: {self.stopped}); "
            f"held-out whitened slowness {self.held_out_before:.4f} -> {self.held_out_best:.4f} "
            f"({change:+.1%}) at step {self.best_step}"
        )
        if self.held_out_refit is not None:
            line += f", {self.held_out_refit:.4f} once whitened again"
        return line


class _NonFinite(Exception):
    """Raised inside :func:`finetune` when the loss, a gradient or the outputs are not finite."""


class _Video:
    """Frames (T, C, H, W) or (T, H, W, C) in memory, any dtype the network takes, with starts."""

    def __init__(
        self, frames: Any, starts: Any, input_shape: tuple[int, int, int], layout: str | None
    ) -> None:
        self.frames = video_frames(frames, input_shape, layout)
        n = len(self.frames)
        self.starts = (
            torch.zeros(n, dtype=torch.bool)
            if starts is None
            else episode_start_mask(starts, n).cpu()
        )

    def __len__(self) -> int:
        return len(self.frames)

    def transitions(self, lo: int, hi: int) -> np.ndarray:
        """Indices t in [lo, hi - 1) whose frame t + 1 continues the same episode."""
        t = torch.arange(lo, hi - 1)
        return t[~self.starts[lo + 1 : hi]].numpy()

    def batch(self, index: np.ndarray, device: torch.device) -> Tensor:
        return to_network_input(self.frames[torch.from_numpy(index)].to(device))


def _outputs(model: HSFA, video: _Video, lo: int, hi: int, device, batch: int) -> Tensor:
    with torch.no_grad():
        parts = [
            model._forward(video.batch(np.arange(i, min(i + batch, hi)), device))
            for i in range(lo, hi, batch)
        ]
    return torch.cat(parts).cpu()


def finetune(
    model: HSFA,
    frames: Any,
    episode_starts: Any = None,
    *,
    held_out: float = HELD_OUT,
    batch_pairs: int = 256,
    lr: float = 3e-4,
    max_steps: int = 2000,
    max_seconds: float | None = None,
    eval_every: int = 100,
    patience: int = 4,
    seed: int = 0,
    refit: bool | str = True,
    layout: str | None = None,
    progress: bool = True,
) -> FinetuneResult:
    """Train all layers of a fitted ``model`` jointly, then refit its top SFA; see the module.

    The held-out frames are the last ``held_out`` of ``frames`` (:func:`held_out_start`); the
    closed-form fit should not have seen them.

    Args:
        frames: (T, C, H, W) or channels-last (T, H, W, C) uint8 pixels or floats, time-ordered.
        episode_starts: (T,) bool, True at the first frame of each episode.
        held_out: fraction of frames at the end scored for early stopping (not trained on).
        batch_pairs: transitions per step (2 x as many frames go through the network).
        lr: Adam's learning rate.
        max_steps, max_seconds: limits of the training loop.
        eval_every: steps between held-out evaluations.
        patience: evaluations without improvement before stopping.
        seed: seed of the transition sampling.
        refit: how the outputs are whitened and ordered by slowness again at the end, on the
            training part: True or "whiten" (:func:`rewhiten_top`: a linear SFA of the
            outputs, their span kept), "sfa" (:func:`refit_top`: the top SFA refitted from its
            expansion) or False (the fine-tuned outputs as they are, no longer whitened).
        layout: "NCHW" or "NHWC", where the frames' shape fits both (see :meth:`HSFA.fit`).
        progress: show a progress bar.

    Raises:
        NotFittedError: the model is not fitted (fit it in closed form first).
        ValueError: too few frames for the held-out split, bad arguments, or a loss that is
            not finite (the weights are then restored to those the call started from).
    """
    _check_finetunable(model)
    if refit not in _REFITS and refit is not False:
        raise ValueError(f"refit must be True, 'whiten', 'sfa' or False, got {refit!r}")
    batch_pairs = check_count(batch_pairs, "batch_pairs", minimum=model.out_features + 1)
    check_non_negative(lr, "lr", positive=True)
    limits = _Limits.checked(max_steps, max_seconds, eval_every, patience)
    video = _Video(frames, episode_starts, model.input_shape, layout)
    run = _FinetuneRun(model, video, check_split(model, len(video), held_out), batch_pairs)
    run.train(lr, limits, np.random.default_rng(seed), progress)
    if run.result.best_step > 0 and refit:
        _REFITS[refit](model, video, run.cut, run.device)
        run.result.held_out_refit = run.held_out_slowness()
    model.train(run.was_training)
    model.finetune_result = run.result
    return run.result


def _check_finetunable(model: HSFA) -> None:
    """Raise NotFittedError or ValueError unless ``model`` is fitted and has parameters."""
    if not model.is_fitted:
        raise NotFittedError("finetune() starts from the closed-form fit: call fit() first")
    if not any(True for _ in model.parameters()):
        raise ValueError(
            "the model has no parameters to train (its weights were turned into buffers, as a "
            "frozen features extractor does): fine-tune the model loaded from its file"
        )


@dataclass(frozen=True)
class _Limits:
    """When :func:`finetune`'s training loop evaluates and stops (its arguments, checked)."""

    max_steps: int
    max_seconds: float | None
    eval_every: int
    patience: int

    @classmethod
    def checked(
        cls, max_steps: int, max_seconds: float | None, eval_every: int, patience: int
    ) -> _Limits:
        max_steps = check_count(max_steps, "max_steps")
        eval_every = check_count(eval_every, "eval_every")
        patience = check_count(patience, "patience")
        if max_seconds is not None:
            check_non_negative(max_seconds, "max_seconds", positive=True)
        return cls(max_steps, max_seconds, eval_every, patience)


class _FinetuneRun:
    """One :func:`finetune` call: the model, its video split at ``cut``, the weights it started
    from, the best weights so far and the :class:`FinetuneResult` being filled in."""

    def __init__(self, model: HSFA, video: _Video, cut: int, batch_pairs: int) -> None:
        self.train_pairs = video.transitions(0, cut)
        if len(self.train_pairs) == 0:
            raise ValueError(
                "the training part has no transitions: every frame is marked as an episode "
                "start; pass episode_starts True only at the first frame of each episode"
            )
        if len(self.train_pairs) < batch_pairs:
            raise ValueError(
                f"the training part has {len(self.train_pairs)} transitions, fewer than "
                f"batch_pairs={batch_pairs}; pass a smaller batch_pairs or more frames"
            )
        self.model, self.video, self.cut, self.batch_pairs = model, video, cut, batch_pairs
        self.device = model.layers[0].reduce.weight.device
        self.result = FinetuneResult()
        self.held_starts = video.starts[cut:].clone()
        self.held_starts[0] = True
        self.start_state = copy.deepcopy(model.state_dict())
        self.best_state = self.start_state
        self.was_training = model.training
        self.stale = 0  # evaluations since the best one

    def held_out_slowness(self) -> float:
        """Whitened slowness of the model's outputs on all held-out frames."""
        outputs = _outputs(self.model, self.video, self.cut, len(self.video), self.device, 256)
        return whitened_slowness(outputs, self.held_starts)

    def train(self, lr: float, limits: _Limits, rng: np.random.Generator, progress: bool) -> None:
        """Run the training loop and leave the model frozen with the best weights; on a
        non-finite loss restore the starting weights (ValueError), on any other exception the
        best so far (re-raised)."""
        model, result = self.model, self.result
        model.eval()  # no layer behaves differently in training; eval keeps the fit's semantics
        result.held_out_before = result.held_out_best = self.held_out_slowness()
        result.history.append((0, result.held_out_before))
        model.requires_grad_(True)
        optimizer = torch.optim.Adam(model.parameters(), lr=lr)
        began = time.perf_counter()
        bar = tqdm(total=limits.max_steps, desc="hSFA finetune", unit="step", disable=not progress)
        try:
            result.stopped = self._loop(optimizer, rng, limits, began, bar)
        except _NonFinite as err:
            self._restore(self.start_state)
            raise ValueError(
                f"the slowness loss or its gradient became non-finite at step {err.args[0]} with "
                f"lr={lr:g}; the weights were restored to those finetune() started from: use a "
                "smaller lr"
            ) from None
        except BaseException:  # Ctrl-C, out of memory, ...: keep the best weights so far, frozen
            self._restore(self.best_state)
            raise
        finally:
            bar.close()
        result.seconds = time.perf_counter() - began
        model.load_state_dict(self.best_state)
        model.requires_grad_(False)

    def _restore(self, state: dict) -> None:
        self.model.load_state_dict(state)
        self.model.requires_grad_(False)
        self.model.train(self.was_training)

    def _loop(
        self,
        optimizer: torch.optim.Optimizer,
        rng: np.random.Generator,
        limits: _Limits,
        began: float,
        bar: tqdm,
    ) -> str:
        """Gradient steps with held-out evaluations until a limit; returns which one."""
        for step in range(1, limits.max_steps + 1):
            loss = self._gradient_step(step, optimizer, rng)
            self.result.steps = step
            bar.update(1)
            bar.set_postfix(loss=f"{loss.item():.4f}", held_out=f"{self.result.held_out_best:.4f}")
            seconds = time.perf_counter() - began
            out_of_time = limits.max_seconds is not None and seconds > limits.max_seconds
            if step % limits.eval_every == 0 or step == limits.max_steps or out_of_time:
                self._evaluate(step)
                if self.stale >= limits.patience:
                    return "patience"
            if out_of_time:
                return "max_seconds"
        return "max_steps"

    def _gradient_step(
        self, step: int, optimizer: torch.optim.Optimizer, rng: np.random.Generator
    ) -> Tensor:
        """One Adam step on the paired slowness of ``batch_pairs`` random transitions; returns
        the loss (a scalar), or raises _NonFinite."""
        n = self.batch_pairs
        t = np.sort(rng.choice(self.train_pairs, n, replace=False))
        y = self.model._forward(self.video.batch(np.concatenate([t, t + 1]), self.device))
        try:
            loss = paired_slowness(y[:n], y[n:])
        except torch.linalg.LinAlgError:  # outputs so large or alike that C is singular
            raise _NonFinite(step) from None
        if not torch.isfinite(loss):
            raise _NonFinite(step)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grads = [p.grad.isfinite().all() for p in self.model.parameters() if p.grad is not None]
        if not torch.stack(grads).all():
            raise _NonFinite(step)
        optimizer.step()
        return loss

    def _evaluate(self, step: int) -> None:
        """Score the held-out frames; keep the weights if they improved, else count it stale."""
        try:
            score = self.held_out_slowness()
        except (ValueError, torch.linalg.LinAlgError):  # NaNs, or collapsed features
            raise _NonFinite(step) from None
        self.result.history.append((step, score))
        if score < self.result.held_out_best:
            self.result.held_out_best, self.result.best_step, self.stale = score, step, 0
            self.best_state = copy.deepcopy(self.model.state_dict())
        else:
            self.stale += 1


@torch.no_grad()
def rewhiten_top(
    model: HSFA, video: _Video, stop: int, device: torch.device, batch: int = 256
) -> None:
    """Whiten and order the network's outputs by slowness again with a linear SFA of the
    outputs themselves on frames ``[0, stop)``, folded into the top SFA before its clipping.

    The outputs keep their span, so the whitened slowness that fine-tuning lowered is kept
    (exactly where no output reaches the clip bound): unlike :func:`refit_top`, which picks
    new directions of the top expansion that are slowest on the training frames alone.
    """
    top = model.layers[-1]
    f = top.extract.n_components
    stats = SlownessStatistics(f)
    for i in range(0, stop, batch):
        index = np.arange(i, min(i + batch, stop))
        y = model._forward(video.batch(index, device))
        stats.update(y, video.starts[torch.from_numpy(index)].to(device))
    linear = SlowFeatureAnalysis(f, f).to(device=device, dtype=top.extract.weight.dtype)
    linear.fit_statistics(stats, name=f"{top.name} outputs (whitened after fine-tuning)")
    w, b = top.extract.weight, top.extract.bias
    b.copy_(b @ linear.weight.T + linear.bias)
    w.copy_(linear.weight @ w)
    top.extract.delta.copy_(linear.delta)
    top.fold_weights()


@torch.no_grad()
def refit_top(
    model: HSFA, video: _Video, stop: int, device: torch.device, batch: int = 256
) -> None:
    """Refit the top layer's last SFA in closed form on frames ``[0, stop)``: its outputs are
    whitened and ordered by slowness again, given the fine-tuned layers below it."""
    top = model.layers[-1]
    stats = SlownessStatistics(top.extract.in_features)
    for i in range(0, stop, batch):
        index = np.arange(i, min(i + batch, stop))
        x = video.batch(index, device)
        for layer in model.layers[:-1]:
            x = layer._forward(x)
        stats.update(top.expanded(x), video.starts[torch.from_numpy(index)].to(device))
    stats.add_noise(top.noise_std)
    top.extract.fit_statistics(stats, name=f"{top.name} SFA (refit after fine-tuning)")
    top.fold_weights()


#: finetune()'s ways of whitening the outputs again at the end
_REFITS = {True: rewhiten_top, "whiten": rewhiten_top, "sfa": refit_top}
