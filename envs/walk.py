"""Random-walk data collection for hSFA / PCA (paper, "Feature Extractors").

A uniformly random policy acts in one environment; an episode is reset whenever it ends (in
the target-free variants only at the episode limit). Row ``t`` of the result holds the
observation the agent saw before acting, its ground-truth position and heading at that moment,
the action it then took, and whether that observation opened an episode (the reset
observation), so temporal differences must not be taken from row ``t - 1`` to row ``t`` where
``episode_starts[t]`` is True. The observation returned by the step that ends an episode is not
recorded, so every complete episode contributes ``max_episode_steps`` rows.

:func:`collect` splits the steps over worker processes if asked: block ``i`` of N consecutive
blocks is collected by its own process with its own episodes and seed ``seed + i``, and starts
a new episode at its first row. ``python -m envs.collect`` (:mod:`envs.collect`) is its command
line; the file format is :mod:`envs.dataset`'s.
"""

from __future__ import annotations

import fcntl
import multiprocessing as mp
import os
import shlex
import shutil
import signal
import socket
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from envs.dataset import FIELDS


@dataclass(frozen=True)
class WorkerTiming:
    """How long one worker's stepping took (environment start-up excluded)."""

    steps: int
    wall_s: float
    cpu_s: float

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.wall_s

    @property
    def steps_per_cpu_s(self) -> float:
        """Steps per second of this process's own CPU time: what a free core would give."""
        return self.steps / self.cpu_s


def _allocate(
    steps: int, obs_shape: tuple[int, ...], scratch: Path | None
) -> dict[str, np.ndarray]:
    """Output arrays of length ``steps``; memory-mapped .npy files in ``scratch`` if given."""
    specs = {
        "observations": ((steps, *obs_shape), np.uint8),
        "positions": ((steps, 2), np.float64),
        "headings": ((steps,), np.float64),
        "actions": ((steps,), np.int64),
        "episode_starts": ((steps,), np.bool_),
    }
    if scratch is None:
        return {key: np.empty(shape, dtype) for key, (shape, dtype) in specs.items()}
    return {
        key: np.lib.format.open_memmap(scratch / f"{key}.npy", "w+", dtype, shape)
        for key, (shape, dtype) in specs.items()
    }


def action_rng(seed: int) -> np.random.Generator:
    """The policy's generator: independent of the environment's, which ``seed`` also seeds."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])


def run_random_policy(
    env_id: str,
    seed: int,
    out: dict[str, np.ndarray],
    start: int,
    stop: int,
    report: Callable[[int], None] | None = None,
) -> WorkerTiming:
    """Fill rows ``start:stop`` of ``out`` with a random walk; returns how long stepping took.

    The environment is reset with ``seed`` at the first row and then whenever an episode
    ends; actions are uniform over the action space, drawn from :func:`action_rng` (seed).
    ``report(n)`` is called now and then with the number of rows written since the last call.
    """
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids; must run in worker processes too)
    from envs.base import agent_ground_truth  # for upstream Miniworld ids, whose info lacks it

    env = gym.make(env_id)
    try:
        steps = stop - start
        actions = action_rng(seed).integers(0, env.action_space.n, size=steps)
        out["actions"][start:stop] = actions
        obs_rows = out["observations"]
        pos_rows, heading_rows, start_rows = (
            out["positions"],
            out["headings"],
            out["episode_starts"],
        )
        obs, info = env.reset(seed=seed)
        new_episode = True
        reported = 0
        began, began_cpu = time.perf_counter(), time.process_time()
        for t in range(steps):
            row = start + t
            obs_rows[row] = obs
            truth = info if "pos" in info else agent_ground_truth(env.unwrapped.agent)
            pos_rows[row] = truth["pos"]
            heading_rows[row] = truth["heading"]
            start_rows[row] = new_episode
            obs, _, terminated, truncated, info = env.step(actions[t])
            new_episode = terminated or truncated
            if new_episode:
                obs, info = env.reset()
            if report is not None and (t + 1) % 200 == 0:
                report(t + 1 - reported)
                reported = t + 1
        timing = WorkerTiming(steps, time.perf_counter() - began, time.process_time() - began_cpu)
        if report is not None:
            report(steps - reported)
    finally:
        env.close()
    return timing


_progress = None  # the worker processes' shared step counter, set by _init_worker


def _die_with_parent(parent: int) -> None:
    """Linux: have the kernel SIGKILL this process when the collecting process dies.

    Without it a worker outlives a killed parent, blocked on the pipe its result goes to.
    """
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    pr_set_pdeathsig = 1
    ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)


def _init_worker(counter, parent: int) -> None:
    global _progress
    _progress = counter
    _die_with_parent(parent)


def _report_shared(n: int) -> None:
    with _progress.get_lock():
        _progress.value += n


def _worker(env_id: str, seed: int, scratch: str, start: int, stop: int) -> WorkerTiming:
    out = {key: np.lib.format.open_memmap(Path(scratch) / f"{key}.npy", "r+") for key in FIELDS}
    timing = run_random_policy(env_id, seed, out, start, stop, report=_report_shared)
    for array in out.values():
        array.flush()
    return timing


def _check_memory(steps: int, obs_shape: tuple[int, ...]) -> None:
    """Refuse a collection whose arrays cannot fit in this machine's memory."""
    need = steps * (int(np.prod(obs_shape)) + 2 * 8 + 8 + 8 + 1)  # the five FIELDS per row
    have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if need > have:
        raise ValueError(
            f"{steps:,} steps need {need / 2**30:,.1f} GiB of memory but this machine has "
            f"{have / 2**30:,.1f} GiB; collect fewer steps (or several files with other seeds)"
        )


def collect(
    env_id: str,
    steps: int,
    seed: int = 0,
    workers: int = 1,
    scratch_dir: Path | None = None,
    progress: bool = True,
    scratch_prefix: str = ".collect-",
) -> tuple[dict[str, np.ndarray], list[WorkerTiming]]:
    """Collect ``steps`` rows of a random walk in ``env_id``.

    Args:
        env_id: a registered gymnasium id (see ``envs.ENV_IDS``).
        steps: total number of rows.
        seed: worker ``i`` uses ``seed + i``.
        workers: processes; each collects one consecutive block of rows.
        scratch_dir: where workers > 1 keep their shared memory-mapped arrays (a temporary
            folder is made inside it and removed on return; the arrays returned then live in
            memory). Defaults to the system temp folder.
        progress: show a tqdm bar.
        scratch_prefix: the start of that temporary folder's name.

    Returns:
        ``(arrays, timings)``: the five arrays documented in the module docstring, and each
        worker's :class:`WorkerTiming`.
    """
    from tqdm import tqdm

    if steps < 1:
        raise ValueError(f"steps must be positive, got {steps}")
    if not 1 <= workers <= steps:
        raise ValueError(f"workers must be between 1 and steps ({steps}), got {workers}")
    obs_shape = _observation_shape(env_id)
    _check_memory(steps, obs_shape)
    bounds = np.linspace(0, steps, workers + 1).round().astype(int)
    bar = tqdm(total=steps, desc=env_id, unit="step", disable=not progress, smoothing=0.1)

    if workers == 1:
        out = _allocate(steps, obs_shape, None)
        with bar:
            timing = run_random_policy(env_id, seed, out, 0, steps, report=bar.update)
        return out, [timing]

    scratch = Path(tempfile.mkdtemp(prefix=scratch_prefix, dir=scratch_dir))
    try:
        shared = _allocate(steps, obs_shape, scratch)
        del shared  # created on disk; workers open them by path
        ctx = mp.get_context("spawn")  # fork: inherited GL contexts, unsafe on some drivers
        counter = ctx.Value("q", 0)
        with (
            bar,
            ProcessPoolExecutor(
                workers, mp_context=ctx, initializer=_init_worker, initargs=(counter, os.getpid())
            ) as pool,
        ):
            futures = [
                pool.submit(_worker, env_id, seed + i, str(scratch), bounds[i], bounds[i + 1])
                for i in range(workers)
            ]
            pending = set(futures)
            try:
                while pending:
                    done, pending = wait(pending, timeout=0.25, return_when=FIRST_EXCEPTION)
                    bar.update(counter.value - bar.n)
                    for future in done:
                        future.result()  # re-raise a worker's exception here
            except BaseException:  # Ctrl-C, SIGTERM, a failed worker: stop the others now
                _stop_workers(pool)
                raise
            bar.update(counter.value - bar.n)
            timings = [f.result() for f in futures]
        out = {
            key: np.array(np.lib.format.open_memmap(scratch / f"{key}.npy", "r")) for key in FIELDS
        }
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return out, timings


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Kill a pool's worker processes at once (``shutdown`` would let them finish)."""
    for process in list(getattr(pool, "_processes", {}).values()):  # no public API in 3.11
        process.kill()
    pool.shutdown(wait=False, cancel_futures=True)


def scratch_prefix(out: Path) -> str:
    return f".{out.name}.collect-{os.getpid()}-"


def remove_stale_scratch(out: Path) -> list[Path]:
    """Remove the scratch folders and half-written files that collections into ``out`` left
    when they were killed (their process no longer exists); returns them."""
    removed = []
    left = [
        *((p, f".{out.name}.collect-") for p in out.parent.glob(f".{out.name}.collect-*-*")),
        *((p, f".{out.name}.") for p in out.parent.glob(f".{out.name}.*-*.tmp")),  # the write
    ]
    for path, prefix in left:
        pid = path.name.removeprefix(prefix).partition("-")[0]
        if not pid.isdigit() or _alive(int(pid)):
            continue
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
        removed.append(path)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def claim_output(out: Path) -> IO[str]:
    """Hold an exclusive ``flock`` on ``.<out>.claim`` beside ``out`` for this collection.

    Returns the open file (closing it, or the process ending, drops the claim). Raises
    FileExistsError naming the holder if another collection into ``out`` runs.
    """
    path = out.with_name(f".{out.name}.claim")
    handle = open(path, "a+")  # noqa: SIM115  (held open while the claim is)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise FileExistsError(
            f"{out} is being collected by {holder}; wait for it to end or stop it"
        ) from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"pid {os.getpid()} on {socket.gethostname()} ({shlex.join(sys.argv)})")
    handle.flush()
    return handle


def _observation_shape(env_id: str) -> tuple[int, ...]:
    import gymnasium as gym

    import envs  # noqa: F401

    if env_id not in gym.envs.registry:
        raise ValueError(f"unknown environment {env_id!r}; known: {', '.join(envs.ENV_IDS)}")
    env = gym.make(env_id)
    try:
        if not hasattr(env.unwrapped, "agent") or len(env.observation_space.shape) != 3:
            raise ValueError(
                f"{env_id} is not a Miniworld environment: a collection records images and the "
                f"agent's position and heading; choose one of {', '.join(envs.ENV_IDS)}"
            )
        return tuple(env.observation_space.shape)
    finally:
        env.close()
