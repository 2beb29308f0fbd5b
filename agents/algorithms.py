"""The algorithms that train a policy, orthogonal to the kind of features extractor.

:data:`ALGORITHMS` is the one table of them: ``"ppo"`` is SB3's PPO (the paper's),
``"recurrent-ppo"`` sb3-contrib's RecurrentPPO, whose policy puts an LSTM between the
features and the MLP heads. Each :class:`Algorithm` names its class, the policy it uses where
PPO uses a ``CnnPolicy`` (the extractor in the policy) or an ``MlpPolicy`` (precomputed
features), and how a trained policy is stepped for evaluation (:meth:`Algorithm.stepper`: a
recurrent one carries its LSTM state from step to step and starts it afresh with each
episode)::

    algorithm = ALGORITHMS["recurrent-ppo"]
    algorithm.policy("MlpPolicy")        # "MlpLstmPolicy"
    agent = algorithm.cls.load("runs/x/model.zip")   # imports sb3-contrib only now
    stepper = algorithm.stepper(agent, n_envs=16)
    probs = stepper.probabilities(observations, envs, episode_starts)

sb3-contrib is imported only when RecurrentPPO is asked for; without it :attr:`Algorithm.cls`
raises :class:`AlgorithmUnavailable` naming the install command.
"""

from __future__ import annotations

import importlib
import json
import os
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

__all__ = [
    "ALGORITHMS",
    "DEFAULT_ALGORITHM",
    "Algorithm",
    "AlgorithmUnavailable",
    "RecurrentStepper",
    "Stepper",
    "algorithm_named",
    "algorithm_of",
    "saved_algorithm",
]

#: what a run without a recorded algorithm (from before it was recorded) was trained with
DEFAULT_ALGORITHM = "ppo"


class AlgorithmUnavailable(ValueError):
    """The package of an algorithm is not installed; the message names the install command."""


class Stepper:
    """Steps a feed-forward policy for evaluation: each step's action probabilities come from
    that step's observations alone.

    Args:
        agent: an SB3 agent with a categorical policy.
        n_envs: the environments it is stepped in.
    """

    def __init__(self, agent: Any, n_envs: int) -> None:
        self.policy, self.n_envs = agent.policy, n_envs

    def probabilities(
        self, observations: np.ndarray, envs: np.ndarray, episode_starts: np.ndarray
    ) -> np.ndarray:
        """The action probabilities (len(envs), n_actions) float64 of the environments
        ``envs`` (indices, ascending), given their observations (len(envs), *obs_shape) and
        whether each is the first of an episode (len(envs),) bool."""
        tensor, _ = self.policy.obs_to_tensor(observations)
        with torch.no_grad():
            probs = self._distribution(tensor, np.asarray(envs), episode_starts).probs
        return probs.double().cpu().numpy()

    def _distribution(self, tensor: torch.Tensor, envs: np.ndarray, starts: np.ndarray) -> Any:
        return self.policy.get_distribution(tensor).distribution

    def predict(
        self, observations: np.ndarray, episode_starts: np.ndarray, deterministic: bool = False
    ) -> np.ndarray:
        """SB3's ``predict`` of all ``n_envs`` environments' actions (n_envs,), given their
        observations (n_envs, *obs_shape) and episode starts (n_envs,) bool."""
        return self.policy.predict(observations, deterministic=deterministic)[0]


class RecurrentStepper(Stepper):
    """Steps an LSTM policy (sb3-contrib's): each environment's hidden and cell state, shape
    (n_layers, n_envs, hidden) each, goes from one step into the next, and the policy sets it
    to zero where a step is the first of an episode."""

    def __init__(self, agent: Any, n_envs: int) -> None:
        super().__init__(agent, n_envs)
        lstm = self.policy.lstm_actor
        shape = (lstm.num_layers, n_envs, lstm.hidden_size)
        device = self.policy.device
        self.state = (torch.zeros(shape, device=device), torch.zeros(shape, device=device))

    def _distribution(self, tensor: torch.Tensor, envs: np.ndarray, starts: np.ndarray) -> Any:
        index = torch.as_tensor(envs, dtype=torch.long, device=self.policy.device)
        state = tuple(s[:, index] for s in self.state)
        starts = torch.as_tensor(np.asarray(starts), dtype=torch.float32, device=index.device)
        distribution, (hidden, cell) = self.policy.get_distribution(tensor, state, starts)
        self.state[0][:, index], self.state[1][:, index] = hidden, cell
        return distribution.distribution

    def predict(
        self, observations: np.ndarray, episode_starts: np.ndarray, deterministic: bool = False
    ) -> np.ndarray:
        state = tuple(s.cpu().numpy() for s in self.state)
        actions, state = self.policy.predict(observations, state, episode_starts, deterministic)
        self.state = tuple(torch.as_tensor(s, device=self.policy.device) for s in state)
        return actions


@dataclass(frozen=True)
class Algorithm:
    """An algorithm a run trains with.

    Attributes:
        name: the ``--algo`` value, as run.json records it.
        title: as tables and messages write it ("RecurrentPPO").
        class_path: ``module:ClassName`` of its SB3 class, imported by :attr:`cls`.
        policies: its policy for each of PPO's: "CnnPolicy" (the extractor in the policy,
            on frames) and "MlpPolicy" (on precomputed features).
        recurrent: its policy carries a state between steps (:class:`RecurrentStepper`).
        takes_rollout_buffer: it builds its rollout buffer from ``rollout_buffer_class`` (an
            advantage floor needs it).
        policy_module: the module its own policy classes come from, as a saved zip records
            them (:func:`saved_algorithm`); "" for an algorithm of SB3's policies.
        install: what installs its package.
    """

    name: str
    title: str
    class_path: str
    policies: Mapping[str, str] = field(
        default_factory=lambda: {"CnnPolicy": "CnnPolicy", "MlpPolicy": "MlpPolicy"}
    )
    recurrent: bool = False
    takes_rollout_buffer: bool = True
    policy_module: str = ""
    install: str = "pip install 'torch-sfa[rl]'"

    @property
    def cls(self) -> type:
        """Its SB3 class (importing its package); :class:`AlgorithmUnavailable` without it."""
        module, name = self.class_path.split(":")
        try:
            return getattr(importlib.import_module(module), name)
        except ImportError as err:
            raise AlgorithmUnavailable(
                f"--algo {self.name} needs the {module.split('.')[0]} package, which is not "
                f"installed ({err}): {self.install}"
            ) from None

    def covers(self, cls: type) -> bool:
        """Whether ``cls`` is this algorithm's class or a subclass (SlownessPPO is a PPO),
        without importing its package."""
        return any(f"{k.__module__}:{k.__qualname__}" == self.class_path for k in cls.__mro__)

    def policy(self, ppo_policy: str) -> str:
        """Its policy where PPO uses ``ppo_policy`` ("CnnPolicy" or "MlpPolicy"); ValueError
        for another one."""
        if ppo_policy not in self.policies:
            raise ValueError(
                f"{self.title} has no policy for PPO's {ppo_policy}: only for "
                f"{' and '.join(self.policies)}"
            )
        return self.policies[ppo_policy]

    def check(self, advantage_floor: float | None = None) -> None:
        """ValueError, naming the fix, for training settings it cannot take."""
        if advantage_floor is not None and not self.takes_rollout_buffer:
            raise ValueError(
                f"advantage_floor replaces PPO's rollout buffer, and {self.title} has its own "
                f"(recurrent) one: drop the advantage floor or train with --algo "
                f"{DEFAULT_ALGORITHM}"
            )

    def stepper(self, agent: Any, n_envs: int) -> Stepper:
        """What steps ``agent``'s policy in ``n_envs`` environments for evaluation."""
        return (RecurrentStepper if self.recurrent else Stepper)(agent, n_envs)


#: the algorithms a run can train with, by their ``--algo`` name
ALGORITHMS: dict[str, Algorithm] = {
    algorithm.name: algorithm
    for algorithm in (
        Algorithm("ppo", "PPO", "stable_baselines3.ppo.ppo:PPO"),
        Algorithm(
            "recurrent-ppo",
            "RecurrentPPO",
            "sb3_contrib.ppo_recurrent.ppo_recurrent:RecurrentPPO",
            policies={"CnnPolicy": "CnnLstmPolicy", "MlpPolicy": "MlpLstmPolicy"},
            recurrent=True,
            takes_rollout_buffer=False,
            policy_module="sb3_contrib.common.recurrent.",
        ),
    )
}


def algorithm_named(name: str | None) -> Algorithm:
    """The algorithm of an ``--algo`` name or run.json's "algorithm" (None: a run from before
    it was recorded, PPO); ValueError naming the choices for an unknown one."""
    name = DEFAULT_ALGORITHM if name is None else name
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; choose one of {', '.join(ALGORITHMS)}")
    return ALGORITHMS[name]


def algorithm_of(agent: Any) -> Algorithm:
    """The algorithm of a built or loaded agent; an agent of another class (A2C) is stepped as
    PPO's: a feed-forward policy."""
    found = [a for a in ALGORITHMS.values() if a.covers(type(agent))]
    return found[0] if found else ALGORITHMS[DEFAULT_ALGORITHM]


def saved_algorithm(path: str | os.PathLike) -> Algorithm | None:
    """The algorithm whose policy an SB3 zip holds, read from the zip's recorded policy class
    (no package imported); None for a file that is no SB3 zip."""
    try:
        with zipfile.ZipFile(path) as zf:
            module = str(json.loads(zf.read("data"))["policy_class"]["__module__"])
    except (OSError, KeyError, TypeError, ValueError, zipfile.BadZipFile):
        return None
    own = [a for a in ALGORITHMS.values() if a.policy_module and module.startswith(a.policy_module)]
    return own[0] if own else ALGORITHMS[DEFAULT_ALGORITHM]
