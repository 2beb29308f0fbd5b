"""Evaluation episodes played by several environments at once, each seeded by its index.

Episode ``i`` of an evaluation with seed ``s`` resets its environment with seed ``s + i`` and
draws its actions from ``envs.walk.action_rng(s + i)``, as the random baseline of
:mod:`envs.baselines` does; the observations of all environments go through the policy as one
batch. Environment ``j`` of ``n`` begins with episode ``j``, and whichever finishes next
begins the next episode not yet begun (an :class:`EpisodeCounter` that the worker processes
share), so none idles while another works through long episodes; once all have begun, the
environments with nothing left park (no stepping, no rendering). An episode's length depends
on its seed and the policy only: the lengths, and their mean, are the same whatever ``n`` is
and whichever environment plays which episode. ::

    env = episode_env("MiniWorld-StarMazeArm-v0", seeds=range(1000, 1100), n_envs=16)
    played = play_episodes(agent, env, range(1000, 1100))  # .lengths, .counts, .end_positions

The random policy's lengths for an (environment, seeds) pair never change, so
:func:`random_baseline` keeps them in a small file per pair and reads them back.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import tempfile
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from tqdm import tqdm

from agents import WorkerVecEnv, algorithm_of
from envs.walk import action_rng
from torch_sfa.io import atomic_path

__all__ = [
    "EpisodeCounter",
    "evaluate",
    "EpisodeSeeds",
    "Episodes",
    "episode_env",
    "play_episodes",
    "random_baseline",
]


class EpisodeCounter:
    """The next episode to begin, shared by processes through a small file locked with
    ``flock`` (picklable: it is its path)."""

    def __init__(self, path: Path, start: int) -> None:
        self.path = Path(path)
        self.path.write_text(str(start))

    def take(self) -> int:
        """The next episode's index; the counter moves on by one."""
        with open(self.path, "r+") as f:
            fcntl.flock(f, fcntl.LOCK_EX)
            episode = int(f.read())
            f.seek(0)
            f.write(str(episode + 1))
            f.truncate()
        return episode


class EpisodeSeeds(gym.Wrapper):
    """Plays episode ``first`` of ``seeds``, then, each time an episode ends, the one that
    ``counter`` hands out, whose index the last step's ``info["next_episode"]`` gives. Once
    all have begun (-1) it parks: it repeats its last observation without stepping or
    rendering, while other environments finish their episodes."""

    def __init__(self, env: gym.Env, seeds: Sequence[int], first: int, counter: EpisodeCounter):
        super().__init__(env)
        self._seeds, self._counter = [int(s) for s in seeds], counter
        self._next = first if first < len(self._seeds) else -1
        self._last: Any = None

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> Any:
        if self._next < 0 and self._last is not None:
            return self._last, {}
        obs, info = self.env.reset(seed=self._seeds[max(self._next, 0)], options=options)
        self._last = obs
        return obs, info

    def step(self, action: Any) -> Any:
        if self._next < 0:
            return self._last, 0.0, False, False, {}
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._last = obs
        if terminated or truncated:
            taken = self._counter.take()
            self._next = taken if taken < len(self._seeds) else -1
            info = {**info, "next_episode": self._next}
        return obs, reward, terminated, truncated, info


def _seeded_task(
    env_id: str,
    seeds: Sequence[int],
    first: int,
    counter: EpisodeCounter,
    wrap_task: Callable[[gym.Env], gym.Env] | None,
) -> gym.Env:
    import envs  # noqa: F401  (registers the ids, also inside the workers)

    env = EpisodeSeeds(gym.make(env_id), seeds, first, counter)
    return env if wrap_task is None else wrap_task(env)


def episode_env(
    env_id: str,
    seeds: Sequence[int],
    n_envs: int = 16,
    workers: int = 2,
    wrap: Callable[[VecEnv], VecEnv] | None = None,
    wrap_task: Callable[[gym.Env], gym.Env] | None = None,
) -> VecEnv:
    """``n_envs`` copies of a task that play the episodes of ``seeds`` between them: copy
    ``j`` begins with episode ``j``, and each copy whose episode ends begins the next one.

    Args:
        workers: processes that step them (:class:`agents.WorkerVecEnv`); 0 steps them in
            this process.
        wrap: a VecEnv wrapper (e.g. a FeatureVecEnv), applied inside each worker.
        wrap_task: a gymnasium wrapper around each copy (e.g. a recorder).
    """
    if n_envs < 1:
        raise ValueError(f"n_envs must be at least 1, got {n_envs}")
    n_envs = min(n_envs, len(seeds))
    scratch = tempfile.TemporaryDirectory(prefix="episodes-")  # removed with the VecEnv
    counter = EpisodeCounter(Path(scratch.name) / "next", start=n_envs)
    fns = [partial(_seeded_task, env_id, list(seeds), j, counter, wrap_task) for j in range(n_envs)]
    if workers == 0:
        env: VecEnv = DummyVecEnv(fns)
        env = env if wrap is None else wrap(env)
    else:
        env = WorkerVecEnv(fns, n_workers=min(workers, n_envs), wrap=wrap)
    env.episode_counter_folder = scratch  # kept alive as long as the environments
    return env


#: what an episode's last ``info`` may say (see ``envs.base``), kept per episode when every
#: episode's says it
END_FLAGS = ("ended_in_start_room", "box_in_start_room", "box_seen")


def _act(rng: np.random.Generator, probs: np.ndarray, deterministic: bool) -> int:
    """An action drawn from ``probs`` (n_actions,) by inverse CDF, or the most likely one."""
    if deterministic:
        return int(probs.argmax())
    return int(min(np.searchsorted(np.cumsum(probs), rng.random(), side="right"), len(probs) - 1))


def play_episodes(
    agent: Any,
    env: VecEnv,
    seeds: Sequence[int],
    deterministic: bool = False,
    progress: bool = False,
) -> Episodes:
    """Play the episodes of ``seeds`` in ``env`` (from :func:`episode_env` with the same seeds).

    Args:
        agent: an SB3 agent with a categorical policy, or None for uniformly random actions.
            Its algorithm's stepper (:meth:`agents.Algorithm.stepper`) gives the action
            probabilities: a recurrent policy's LSTM state goes from each step of an
            environment into its next and starts afresh with each episode.
        deterministic: take each step's most likely action instead of sampling it.

    Returns:
        The episodes in the order of ``seeds``: their lengths (len(seeds),), how often each
        action was taken over their steps (n_actions,), and where the agent was when each
        ended, (len(seeds), 2) x and z (None if the environment's ``info`` has no "pos"),
        and each episode's end flags of :data:`END_FLAGS` (None where an episode's last
        ``info`` lacks one).
    """
    n, n_actions, total = env.num_envs, int(env.action_space.n), len(seeds)
    episode = np.arange(n)  # the episode that each environment plays (total: none counted)
    rngs = [action_rng(int(seeds[i])) for i in episode]
    lengths, steps = np.zeros(total, np.int64), np.zeros(n, np.int64)
    ends = np.full((total, 2), np.nan)
    flags = {name: np.full(total, -1, np.int8) for name in END_FLAGS}  # -1: not reported
    finished = 0
    counts = np.zeros(n_actions, np.int64)
    stepper = None if agent is None else algorithm_of(agent).stepper(agent, n)
    starts = np.ones(n, bool)  # whether each environment's observation begins an episode
    observations = env.reset()
    with tqdm(total=total, unit="episode", disable=not progress, leave=False) as bar:
        while finished < total:
            active = episode < total
            if agent is None:  # drawn as envs.baselines draws them
                actions = np.array([rng.integers(n_actions) for rng in rngs])
            else:  # only the environments still playing a counted episode go through it
                actions = np.zeros(n, dtype=np.int64)
                playing = np.flatnonzero(active)
                probs = []
                if len(playing):
                    probs = stepper.probabilities(observations[playing], playing, starts[playing])
                for j, p in zip(playing, probs, strict=True):
                    actions[j] = _act(rngs[j], p, deterministic)
            counts += np.bincount(actions[active], minlength=n_actions)
            observations, _, dones, infos = env.step(actions)
            starts = np.asarray(dones, bool)
            steps += 1
            for j in np.flatnonzero(dones):
                if active[j]:
                    lengths[episode[j]] = steps[j]
                    ends[episode[j]] = infos[j].get("pos", np.nan)  # the step's, before a reset
                    for name, flag in flags.items():
                        flag[episode[j]] = infos[j].get(name, -1)
                    finished += 1
                    bar.update()
                following = infos[j]["next_episode"]
                episode[j] = following if following >= 0 else total
                if following >= 0:
                    rngs[j] = action_rng(int(seeds[following]))
            steps[dones] = 0
    if np.isnan(ends).all():  # an environment without ground truth
        return Episodes(lengths, counts)
    known = {name: None if (flag < 0).any() else flag == 1 for name, flag in flags.items()}
    return Episodes(lengths, counts, ends, **known)


@dataclass(frozen=True)
class Episodes:
    """One policy's episodes: their lengths (n,), how often it took each action
    (n_actions,), where each ended, (n, 2) x and z, whether in the room it began in, (n,),
    whether the box stood in that room, (n,), and whether the box came into view, (n,)
    (None: not known)."""

    lengths: np.ndarray
    counts: np.ndarray
    end_positions: np.ndarray | None = None
    ended_in_start_room: np.ndarray | None = None
    box_in_start_room: np.ndarray | None = None
    box_seen: np.ndarray | None = None

    def summary(self, action_names: Sequence[str]) -> dict[str, Any]:
        """evaluation.json's entry: mean, min, max, action shares, lengths and end positions."""
        shares = self.counts / max(1, int(self.counts.sum()))
        ends = None if self.end_positions is None else np.round(self.end_positions, 3).tolist()
        flags = {name: getattr(self, name) for name in END_FLAGS}
        return {
            "mean": float(self.lengths.mean()),
            "min": int(self.lengths.min()),
            "max": int(self.lengths.max()),
            "actions": dict(zip(action_names, np.round(shares, 4).tolist(), strict=True)),
            "lengths": self.lengths.tolist(),
            "end_positions": ends,
            **{name: None if flag is None else flag.tolist() for name, flag in flags.items()},
        }


def _envs_version() -> str:
    """A digest of the environments' source and of this module's (the episode scheme): a
    cached baseline of other code is not reused."""
    import envs

    digest = hashlib.sha256()
    for path in [*sorted(Path(envs.__file__).parent.glob("*.py")), Path(__file__)]:
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:12]


def _cached_episodes(saved: dict, expected: dict[str, Any]) -> Episodes | None:
    """A cached baseline's episodes if the file is what it says (``expected``'s entries match,
    whole positive lengths, action counts that add up to them); None if not."""
    if any(saved[key] != value for key, value in expected.items()):
        return None
    lengths, counts = np.asarray(saved["lengths"]), np.asarray(saved["counts"])
    whole = lengths.dtype.kind == counts.dtype.kind == "i"
    if not whole or lengths.ndim != 1 or counts.ndim != 1 or lengths.size == 0:
        return None
    if lengths.min() < 1 or counts.min() < 0 or counts.sum() != lengths.sum():
        return None
    ends = saved.get("end_positions")
    ends = None if ends is None else np.asarray(ends, float)
    flags = {name: saved.get(name) for name in END_FLAGS}
    flags = {name: None if flag is None else np.asarray(flag, bool) for name, flag in flags.items()}
    if ends is not None and ends.shape != (lengths.size, 2):
        return None
    if any(flag is not None and flag.shape != lengths.shape for flag in flags.values()):
        return None
    return Episodes(lengths, counts, ends, **flags)


def random_baseline(
    env_id: str,
    seed: int,
    episodes: int,
    cache: Path | None,
    n_envs: int = 16,
    workers: int = 2,
) -> tuple[Episodes, Path | None]:
    """The random policy's episodes ``seed .. seed + episodes - 1`` of ``env_id``, and the
    file they were read from or saved to (``cache``, a folder; None: computed, not kept).

    A cached file counts only for the same environment id, seeds and environment source; a
    damaged one is recomputed and replaced.
    """
    version = _envs_version()
    path = None
    if cache is not None:
        path = cache / f"{env_id}_seed{seed}_{episodes}episodes_{version}.json"
        try:
            saved = json.loads(path.read_text())
            kept = _cached_episodes(saved, {"env": env_id, "seed": seed, "envs_version": version})
            if kept is not None and len(kept.lengths) == episodes:
                return kept, path
        except (FileNotFoundError, ValueError, KeyError, TypeError, AttributeError):
            pass
    seeds = range(seed, seed + episodes)
    env = episode_env(env_id, seeds, n_envs, workers)
    try:
        result = play_episodes(None, env, seeds)
    finally:
        env.close()
    if path is not None:
        record = {"env": env_id, "seed": seed, "episodes": episodes, "envs_version": version}
        record |= {k: None if v is None else v.tolist() for k, v in asdict(result).items()}
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as tmp:
                tmp.write_text(json.dumps(record) + "\n")
        except OSError as err:  # the baseline is measured: not keeping it is no reason to stop
            warnings.warn(f"the random baseline was not kept in {path}: {err}", stacklevel=2)
            path = None
    return result, path


def evaluate(
    agent: Any,
    env_id: str,
    seeds: Sequence[int],
    n_envs: int = 16,
    workers: int = 2,
    wrap: Any = None,
    deterministic: bool = False,
    progress: bool = False,
) -> Episodes:
    """The episodes of ``seeds`` played by ``agent`` in ``n_envs`` copies of ``env_id``,
    episode i seeded by ``seeds[i]``; ``wrap`` converts the observations (in the workers)."""
    env: VecEnv = episode_env(env_id, seeds, n_envs, workers, wrap)
    try:
        return play_episodes(agent, env, seeds, deterministic, progress)
    finally:
        env.close()
