"""Environments stepped in a few worker processes, several environments to each.

SB3's SubprocVecEnv starts one process per environment: on a machine with two CPUs, sixteen
rendering processes only take turns. :class:`WorkerVecEnv` splits the environments into
``n_workers`` consecutive slices, each a DummyVecEnv stepped by one process with its own
headless OpenGL context, and the workers step at the same time. ``wrap`` applies a VecEnv
wrapper inside every worker, so that work per observation, such as a frozen features extractor
(:class:`agents.FeatureVecEnv`), runs in parallel too, batched over the worker's slice.

A worker that dies (killed, out of memory, a crash in the renderer) surfaces as
:class:`WorkerDiedError`, which names the worker, its process id and how it ended, instead of a
bare ``EOFError`` from a pipe; the other workers are stopped.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.common.vec_env.base_vec_env import (
    CloudpickleWrapper,
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

__all__ = ["WorkerDiedError", "WorkerVecEnv"]

_PIPE_ERRORS = (EOFError, BrokenPipeError, ConnectionResetError, OSError)


class WorkerDiedError(RuntimeError):
    """A worker process of a :class:`WorkerVecEnv` ended while its environments were in use."""


def _serve(remote: Connection, parent_remote: Connection, payload: CloudpickleWrapper) -> None:
    """A worker: one VecEnv over its slice of the environments, driven by the parent's commands."""
    parent_remote.close()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the training process to handle
    torch.set_num_threads(1)  # one worker per CPU
    env_fns, wrap = payload.var
    envs = DummyVecEnv(env_fns)
    venv = envs if wrap is None else wrap(envs)
    commands: dict[str, Callable[..., Any]] = {
        "step": venv.step,
        "get_attr": venv.get_attr,
        "set_attr": venv.set_attr,
        "env_method": lambda name, args, kwargs, indices: venv.env_method(
            name, *args, indices=indices, **kwargs
        ),
        "env_is_wrapped": venv.env_is_wrapped,
    }
    try:
        remote.send((venv.observation_space, venv.action_space))
        while True:
            command, args = remote.recv()
            if command == "close":
                break
            if command == "reset":
                seeds, options = args
                envs._seeds = list(seeds)  # each environment its own, as in the parent
                envs.set_options(options)
                remote.send((venv.reset(), envs.reset_infos))
            else:
                remote.send(commands[command](*args))
    except (EOFError, ConnectionError, KeyboardInterrupt):  # BrokenPipe, ConnectionReset
        pass  # the training process has gone: nobody to answer
    finally:
        venv.close()
        remote.close()


def _how_it_ended(process: mp.process.BaseProcess) -> str:
    process.join(timeout=2.0)
    code = process.exitcode
    if code is None:
        return "stopped answering"
    if code < 0:
        return f"was killed by {signal.Signals(-code).name}"
    return f"exited with code {code}"


class WorkerVecEnv(VecEnv):
    """``len(env_fns)`` environments stepped by ``n_workers`` processes.

    Worker ``i`` holds a consecutive slice of the environments (sizes differ by at most one)
    in a DummyVecEnv, optionally wrapped by ``wrap``; the workers step in parallel. Results
    come back in the order of ``env_fns``, the same as one ``wrap(DummyVecEnv(env_fns))``
    gives for the same seeds and actions.

    Args:
        env_fns: functions that build the environments (called inside the workers).
        n_workers: processes (default 2, one per CPU of the project's machine); at most one
            per environment.
        wrap: a picklable ``VecEnv -> VecEnv`` applied in each worker, e.g.
            ``functools.partial(FeatureVecEnv, extractor_class=HSFAExtractor, model=path)``.
        start_method: multiprocessing start method; "forkserver" (the default where
            available) forks each worker from a server process that has imported this
            module (torch, SB3) but no OpenGL, so that workers share no OpenGL state.

    Raises:
        WorkerDiedError: from any call after a worker has ended; the message names it.
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        n_workers: int = 2,
        wrap: Callable[[VecEnv], VecEnv] | None = None,
        start_method: str | None = None,
    ) -> None:
        if n_workers < 1:
            raise ValueError(f"n_workers must be at least 1, got {n_workers}")
        n_envs = len(env_fns)
        bounds = np.linspace(0, n_envs, min(n_workers, n_envs) + 1).round().astype(int)
        self.slices = [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        if start_method is None:
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        ctx = mp.get_context(start_method)
        if start_method == "forkserver":  # once its server runs, a later call changes nothing
            # the server imports torch and SB3 (this module; no OpenGL, and not the caller's
            # __main__, which may import Miniworld) once, and each worker forked from it
            # starts with them: a second WorkerVecEnv starts in half the time. This replaces
            # a preload list set before the first WorkerVecEnv.
            ctx.set_forkserver_preload([__name__])
        self.remotes: list[Connection] = []
        self.processes: list[mp.process.BaseProcess] = []
        self.closed = False
        self.pending = [True] * len(self.slices)  # which workers owe an answer
        for part in self.slices:
            remote, work_remote = ctx.Pipe()
            payload = CloudpickleWrapper((list(env_fns[part]), wrap))
            process = ctx.Process(target=_serve, args=(work_remote, remote, payload), daemon=True)
            process.start()
            work_remote.close()
            self.remotes.append(remote)
            self.processes.append(process)
        observation_space, action_space = self._gather()[0]
        super().__init__(n_envs, observation_space, action_space)

    def _died(self, w: int) -> None:
        process, part = self.processes[w], self.slices[w]
        how = _how_it_ended(process)
        self._terminate()
        raise WorkerDiedError(
            f"environment worker {w} (pid {process.pid}, environments {part.start} to "
            f"{part.stop - 1}) {how}"
        )

    def _send(self, w: int, command: str, *args: Any) -> None:
        try:
            self.remotes[w].send((command, args))
        except _PIPE_ERRORS:
            self._died(w)
        self.pending[w] = True

    def _gather(self, workers: Sequence[int] | None = None) -> list[Any]:
        """The answer of each worker (all by default), in worker order."""
        answers = []
        for w in range(len(self.remotes)) if workers is None else workers:
            try:
                answers.append(self.remotes[w].recv())
            except _PIPE_ERRORS:
                self._died(w)
            self.pending[w] = False
        return answers

    def step_async(self, actions: np.ndarray) -> None:
        for w, part in enumerate(self.slices):
            self._send(w, "step", actions[part])

    def step_wait(self) -> VecEnvStepReturn:
        answers = self._gather()
        obs, rewards, dones, infos = zip(*answers, strict=True)
        return (
            np.concatenate(obs),
            np.concatenate(rewards),
            np.concatenate(dones),
            [info for part in infos for info in part],
        )

    def reset(self) -> VecEnvObs:
        for w, part in enumerate(self.slices):
            self._send(w, "reset", self._seeds[part], self._options[part])
        obs, reset_infos = zip(*self._gather(), strict=True)
        self.reset_infos = [info for part in reset_infos for info in part]
        self._reset_seeds()
        self._reset_options()
        return np.concatenate(obs)

    def _per_env(self, command: str, indices: VecEnvIndices, *args: Any) -> list[Any]:
        """``command(*args, local indices)`` on each worker that holds some of ``indices``."""
        wanted = self._get_indices(indices)
        asked: dict[int, list[int]] = {}  # worker -> the global indices it was asked for
        for w, part in enumerate(self.slices):
            mine = [i for i in wanted if part.start <= i < part.stop]
            if mine:
                self._send(w, command, *args, [i - part.start for i in mine])
                asked[w] = mine
        by_env: dict[int, Any] = {}
        for mine, answer in zip(asked.values(), self._gather(list(asked)), strict=True):
            by_env.update(zip(mine, answer or [None] * len(mine), strict=True))
        return [by_env[i] for i in wanted]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self._per_env("get_attr", indices, attr_name)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._per_env("set_attr", indices, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **kwargs: Any
    ) -> list[Any]:
        return self._per_env("env_method", indices, method_name, method_args, kwargs)

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        return self._per_env("env_is_wrapped", indices, wrapper_class)

    def get_images(self) -> Sequence[np.ndarray | None]:
        return self.env_method("render")

    def _terminate(self) -> None:
        for process in self.processes:
            if process.is_alive():
                process.terminate()
        for process in self.processes:
            process.join(timeout=5.0)
        for remote in self.remotes:
            remote.close()
        self.closed = True

    def close(self) -> None:
        if self.closed:
            return
        for w, remote in enumerate(self.remotes):
            try:
                # an answer still owed (a step interrupted by a signal) is read and dropped
                if self.pending[w] and remote.poll(10.0):
                    remote.recv()
                remote.send(("close", ()))
            except _PIPE_ERRORS:
                pass  # that worker has gone already
        for process in self.processes:
            process.join(timeout=10.0)
        self._terminate()
