"""One recipe per kind of features extractor: how it becomes a PPO agent.

A :class:`Recipe` owns everything that differs between the kinds: its own settings (a
frozen :class:`Options` dataclass with defaults and checks), the wrappers its environments
need, its policy and algorithm, what it saves beside the agent and how that is restored,
and how the trained agent becomes one that acts on raw pixels. :data:`RECIPES` holds the
built-in kinds; :func:`agents.make_ppo` builds any of them in one call::

    recipe = RECIPES["hsfa"]
    options = recipe.options(model="models/starmaze_hsfa.pt", precompute_features=True)
    env = recipe.feature_wrap(options, "cpu")(env)  # the fast path's features
    agent = recipe.build(env, options, policy_kwargs={}, seed=0)

The algorithm is orthogonal to the kind (:mod:`agents.algorithms`): :meth:`Recipe.build`
trains with PPO unless told another, whose policy takes the place of the recipe's PPO
policy; a kind with an algorithm of its own (SlownessPPO) refuses the others.

A new kind is a :class:`Recipe` subclass passed to :func:`register`; nothing else in the
project compares extractor names.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Mapping
from functools import partial
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.torch_layers import NatureCNN
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import VecEnv

from torch_sfa import HSFA

from .algorithms import ALGORITHMS, DEFAULT_ALGORITHM, Algorithm
from .cnn import CustomCNN
from .extractors import FittedFeaturesExtractor, HSFAExtractor, PCAExtractor
from .feature_env import FeatureVecEnv
from .image_pca import ImagePCA
from .online import (
    DEFAULT_REFITS,
    DEFAULT_WINDOW,
    OnlineHSFALogger,
    OnlineHSFAVecEnv,
    find_online,
    saved_online_hsfa,
)
from .pixel_agent import pixel_agent
from .slowness_ppo import DEFAULT_SLOWNESS_COEF, DEFAULT_SLOWNESS_HEAD, SlownessPPO

__all__ = [
    "RECIPES",
    "FittedOptions",
    "HSFAOptions",
    "FittedRecipe",
    "OnlineOptions",
    "Options",
    "Recipe",
    "SlownessOptions",
    "register",
]

EnvWrap = Callable[[VecEnv], VecEnv]


@dataclasses.dataclass(frozen=True)
class Options:
    """A kind's own settings (the CNNs have none). Subclasses add fields with defaults."""

    #: fields that may differ when a run is resumed (e.g. where its model file was)
    resumable_changes: ClassVar[tuple[str, ...]] = ()

    def record(self) -> dict[str, Any]:
        """The options as run.json keeps them (JSON types)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.as_kwargs().items()}

    @classmethod
    def from_record(cls, settings: Mapping[str, Any]) -> Options:
        """The options a run was trained with, from its run.json; a key it lacks (a run from
        before the option was recorded) takes its default."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in settings.items() if k in names})

    def differences(self, other: Options) -> list[tuple[str, Any, Any]]:
        """(field, self's value, other's) where two runs' options differ, apart from
        :attr:`resumable_changes`."""
        mine, theirs = self.record(), other.record()
        return [
            (key, mine[key], theirs.get(key))
            for key in mine
            if key not in self.resumable_changes and mine[key] != theirs.get(key)
        ]

    def describe(self) -> list[str]:
        """How these options differ from the defaults, as parts of a table's row label."""
        return []

    def as_kwargs(self) -> dict[str, Any]:
        """The options as keyword arguments (of :meth:`Recipe.options`, ``make_ppo``)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


@dataclasses.dataclass(frozen=True)
class FittedOptions(Options):
    """Settings of a model fitted on random-walk frames before PPO (hSFA, PCA).

    Attributes:
        model: the fitted model's file.
        precompute_features: compute the frozen features once per step in a
            :class:`FeatureVecEnv` and train an MlpPolicy on them (the fast path).
        feature_scale: the features are multiplied by it before the policy's MLP.
    """

    model: str | None = None
    precompute_features: bool = False
    feature_scale: float = 1.0

    resumable_changes: ClassVar[tuple[str, ...]] = ("model",)

    def describe(self) -> list[str]:
        return [f"features x{self.feature_scale:g}"] if self.feature_scale != 1.0 else []


@dataclasses.dataclass(frozen=True)
class HSFAOptions(FittedOptions):
    """:class:`FittedOptions` of the hSFA, which can also be trained.

    Attributes:
        trainable: train the hSFA with the policy, end to end.
    """

    trainable: bool = False


@dataclasses.dataclass(frozen=True)
class OnlineOptions(Options):
    """Settings of the online hSFA (:class:`OnlineHSFAVecEnv`): the steps after which it is
    fitted on the agent's frames, the latest frames the fits use, and whether a refit's
    features are rotated onto the previous ones."""

    refit_at: tuple[int, ...] = DEFAULT_REFITS
    window: int = DEFAULT_WINDOW
    align: bool = True

    def __post_init__(self) -> None:
        refits = self.refit_at
        if isinstance(refits, (int, np.integer)) and not isinstance(refits, bool):
            refits = (refits,)  # one fit
        try:
            refits = tuple(int(s) for s in refits)
        except (TypeError, ValueError):
            raise ValueError(
                f"refit_at is a sequence of step counts, e.g. (10_000, 20_000); got {refits!r}"
            ) from None
        object.__setattr__(self, "refit_at", refits)

    def record(self) -> dict[str, Any]:
        return {"online": super().record()}

    @classmethod
    def from_record(cls, settings: Mapping[str, Any]) -> Options:
        return super().from_record(settings.get("online") or {})

    def describe(self) -> list[str]:
        parts = [] if self.align else ["no alignment"]
        if self.refit_at != tuple(DEFAULT_REFITS):
            parts.append("fits at " + "/".join(f"{s / 1000:g}k" for s in self.refit_at))
        if self.window != DEFAULT_WINDOW:
            parts.append(f"window {self.window:,}")
        return parts


@dataclasses.dataclass(frozen=True)
class SlownessOptions(Options):
    """Settings of :class:`SlownessPPO`: the slowness loss's weight and the outputs of the
    linear head it is taken on (0: on NatureCNN's 512 features)."""

    slowness_coef: float = DEFAULT_SLOWNESS_COEF
    slowness_head: int = DEFAULT_SLOWNESS_HEAD

    @classmethod
    def from_record(cls, settings: Mapping[str, Any]) -> Options:
        # runs from before the head existed took the loss on the features
        return super().from_record({"slowness_head": 0, **settings})

    def describe(self) -> list[str]:
        parts = []
        if self.slowness_coef != DEFAULT_SLOWNESS_COEF:
            parts.append(f"slowness {self.slowness_coef:g}")
        if self.slowness_head != DEFAULT_SLOWNESS_HEAD:
            head = self.slowness_head
            parts.append(f"head of {head}" if head else "loss on the 512 features")
        return parts


class Recipe:
    """How one kind of features extractor becomes a PPO agent: the base recipe is a CNN
    trained end to end by SB3's CnnPolicy (NatureCNN)."""

    name: ClassVar[str] = "naturecnn"
    options_class: ClassVar[type[Options]] = Options
    #: its own algorithm where it has one (a PPO subclass), else PPO: then it trains with any
    #: of :data:`agents.algorithms.ALGORITHMS`
    algorithm: ClassVar[type[PPO]] = PPO
    #: its features come from a model fitted before training (``model=``)
    fitted: ClassVar[bool] = False

    def options(self, **values: Any) -> Options:
        """This kind's options from keyword values; ValueError for one it does not have or
        a combination :meth:`check` refuses."""
        names = [f.name for f in dataclasses.fields(self.options_class)]
        unknown = sorted(set(values) - set(names))
        if unknown:
            has = f"its options: {', '.join(names)}" if names else "it has no options"
            raise ValueError(f"the {self.name} extractor takes no {', '.join(unknown)} ({has})")
        for field in dataclasses.fields(self.options_class):  # switches: True or False only
            value = values.get(field.name, field.default)
            if isinstance(field.default, bool) and not isinstance(value, bool):
                raise ValueError(f"{field.name} must be True or False, got {value!r}")
        options = self.options_class(**values)
        self.check(options)
        return options

    def check(self, options: Options) -> None:
        """ValueError, naming the problem, for options that do not go together."""

    def check_training(self, options: Options, steps: int, n_envs: int) -> None:
        """ValueError for options that do not suit a training of ``steps`` environment
        steps in ``n_envs`` environments."""

    def precomputed(self, options: Options) -> bool:
        """Whether PPO trains an MLP on features computed in the environments' wrappers
        (then the training process needs few threads)."""
        return False

    def feature_wrap(self, options: Options, device: torch.device | str) -> EnvWrap | None:
        """The wrapper that turns the (worker) environments' frames into the features the
        policy trains on, or None: it acts on the frames."""
        return None

    def wrap_env(self, env: VecEnv, options: Options, **kwargs: Any) -> VecEnv:
        """``env`` as the agent trains on it, in this process (``kwargs``: the wrapper's
        runtime settings such as ``device``)."""
        return env

    def policy(self, options: Options) -> tuple[str, dict[str, Any]]:
        """SB3's PPO policy name ("CnnPolicy" on frames, "MlpPolicy" on precomputed features)
        and this kind's ``policy_kwargs``; another algorithm uses its counterpart
        (:meth:`Algorithm.policy`)."""
        return "CnnPolicy", {}

    def algorithm_kwargs(self, options: Options) -> dict[str, Any]:
        """Arguments of :attr:`algorithm` beyond PPO's."""
        return {}

    def agent_extractor(self, options: Options) -> type | None:
        """The features extractor class of a run's final agent (its model.zip, which acts on
        frames); None where this kind does not fix one."""
        name, kwargs = self.policy(options)
        return kwargs.get("features_extractor_class", NatureCNN if name == "CnnPolicy" else None)

    def algorithm_class(self, algorithm: Algorithm) -> type:
        """The class that trains this kind with ``algorithm``: its own :attr:`algorithm` where
        that is a kind of ``algorithm``, else ``algorithm``'s; ValueError, naming the
        combination and the fix, for a kind whose own algorithm is another."""
        if self.algorithm is not PPO:  # its own PPO subclass: only with PPO
            if algorithm.covers(self.algorithm):
                return self.algorithm
            raise ValueError(
                f"the {self.name} extractor trains with its own {self.algorithm.__name__}, which "
                f"--algo {algorithm.name} cannot replace: train it with --algo "
                f"{DEFAULT_ALGORITHM}, or choose another extractor"
            )
        return algorithm.cls

    def build(
        self,
        env: VecEnv,
        options: Options,
        policy_kwargs: dict[str, Any],
        algorithm: Algorithm | None = None,
        **ppo_kwargs: Any,
    ) -> PPO:
        """A new agent on ``env`` (wrapped by :meth:`wrap_env`), trained by ``algorithm``
        (default PPO) with its policy for this kind's."""
        algorithm = algorithm or ALGORITHMS[DEFAULT_ALGORITHM]
        cls = self.algorithm_class(algorithm)
        env = self.wrap_env(env, options, device=ppo_kwargs.get("device", "auto"))
        policy, own = self.policy(options)
        kwargs = {**ppo_kwargs, **self.algorithm_kwargs(options)}
        return cls(algorithm.policy(policy), env, policy_kwargs={**policy_kwargs, **own}, **kwargs)

    def feature_bound(self, options: Options, feature_model: Path) -> float | None:
        """The bound the policy's input features are clipped to, for the diagnostics of
        saturation; None where the policy sees no clipped features."""
        return None

    def callbacks(self, env: VecEnv) -> list[BaseCallback]:
        """Callbacks that log this kind's own curves."""
        return []

    def checkpoint_state(self, env: VecEnv, folder: Path) -> Callable[[], None] | None:
        """What writes this kind's state beside a checkpoint of the agent into ``folder``
        (None: the agent's zip holds all of it)."""
        return None

    def restore(self, env: VecEnv, folder: Path, steps: int) -> None:
        """Restore the state :meth:`checkpoint_state` wrote beside a checkpoint of step
        ``steps``; ValueError if it cannot be."""

    def pixel_agent(self, model: PPO, env: VecEnv, options: Options, feature_model: Path) -> PPO:
        """The trained agent as one that acts on raw frames, saving what it needs to
        ``feature_model``."""
        return model

    def checkpoint_wrap(
        self, options: Options, folder: Path, steps: int, feature_model: Callable[[], Path],
        device: torch.device | str,
    ) -> EnvWrap | None:  # fmt: skip
        """For a checkpoint of step ``steps`` whose policy acts on precomputed features, the
        wrapper that gives it the features it trained on (``feature_model()``: the run's
        checked copy of its model); None: its policy acts on frames."""
        return None


class CustomCNNRecipe(Recipe):
    """The paper's CustomCNN, trained end to end."""

    name = "customcnn"

    def policy(self, options: Options) -> tuple[str, dict[str, Any]]:
        return "CnnPolicy", {"features_extractor_class": CustomCNN}


class FittedRecipe(Recipe):
    """A model fitted on random-walk frames before PPO, frozen (unless trainable): its
    features in the policy, or precomputed in the environments (the fast path)."""

    options_class = FittedOptions
    fitted = True
    extractor_class: ClassVar[type[FittedFeaturesExtractor]]

    def check(self, options: Options) -> None:
        if options.model is None:
            raise ValueError(f"the {self.name} extractor needs a fitted model: pass model=")

    def precomputed(self, options: Options) -> bool:
        return options.precompute_features

    def fit_model(self, observations: np.ndarray, episode_starts: np.ndarray) -> torch.nn.Module:
        """A model fitted on (T, H, W, C) uint8 frames, with the paper's architecture."""
        raise NotImplementedError

    def feature_wrap(self, options: Options, device: torch.device | str) -> EnvWrap | None:
        if not options.precompute_features:
            return None
        return self._features(options.model, device, options.feature_scale)

    def _features(self, model: str | os.PathLike, device: Any, scale: float) -> EnvWrap:
        return partial(
            FeatureVecEnv,
            extractor_class=self.extractor_class,
            device=device,
            model=str(model),
            scale=scale,
        )

    def wrap_env(self, env: VecEnv, options: Options, **kwargs: Any) -> VecEnv:
        if options.precompute_features and len(env.observation_space.shape) > 1:
            return self.feature_wrap(options, kwargs.get("device", "cpu"))(env)  # frames here
        return env

    def policy(self, options: Options) -> tuple[str, dict[str, Any]]:
        if options.precompute_features:
            return "MlpPolicy", {}
        kwargs: dict[str, Any] = dict(model=options.model, **self._extractor_options(options))
        if options.feature_scale != 1.0:
            kwargs["scale"] = options.feature_scale
        return "CnnPolicy", dict(
            features_extractor_class=self.extractor_class, features_extractor_kwargs=kwargs
        )

    def _extractor_options(self, options: Options) -> dict[str, Any]:
        """This kind's own arguments of its features extractor."""
        return {}

    def agent_extractor(self, options: Options) -> type | None:
        return self.extractor_class

    def pixel_agent(self, model: PPO, env: VecEnv, options: Options, feature_model: Path) -> PPO:
        if not options.precompute_features:
            return model
        pixels = env.get_attr("observation_space", indices=[0])[0]
        return pixel_agent(
            model, pixels, feature_model, self.extractor_class, options.feature_scale
        )

    def checkpoint_wrap(
        self, options: Options, folder: Path, steps: int, feature_model: Callable[[], Path],
        device: torch.device | str,
    ) -> EnvWrap | None:  # fmt: skip
        if not options.precompute_features:
            return None
        return self._features(feature_model(), device, options.feature_scale)


class HSFARecipe(FittedRecipe):
    """The paper's hSFA (:class:`HSFAExtractor`)."""

    name = "hsfa"
    options_class = HSFAOptions
    extractor_class = HSFAExtractor

    def check(self, options: Options) -> None:
        super().check(options)
        if options.trainable and options.precompute_features:
            raise ValueError("precomputed features need a frozen model: not trainable")

    def _extractor_options(self, options: Options) -> dict[str, Any]:
        return {"trainable": True} if options.trainable else {}

    def fit_model(self, observations: np.ndarray, episode_starts: np.ndarray) -> HSFA:
        shape = (observations.shape[-1], *observations.shape[1:3])
        return HSFA.paper(input_shape=shape).fit(observations, episode_starts, progress=False)

    def feature_bound(self, options: Options, feature_model: Path) -> float | None:
        if not options.precompute_features:
            return None
        return HSFA.load(feature_model).clip * options.feature_scale


class PCARecipe(FittedRecipe):
    """Image PCA (:class:`PCAExtractor`), the paper's linear baseline."""

    name = "pca"
    extractor_class = PCAExtractor

    def fit_model(self, observations: np.ndarray, episode_starts: np.ndarray) -> ImagePCA:
        return ImagePCA((observations.shape[-1], *observations.shape[1:3])).fit(observations)


class OnlineHSFARecipe(Recipe):
    """An hSFA fitted on the agent's own frames while it trains (:class:`OnlineHSFAVecEnv`),
    under an MlpPolicy; the saved agent carries the last fit."""

    name = "hsfa-online"
    options_class = OnlineOptions

    def check(self, options: Options) -> None:
        if options.window < 1:
            raise ValueError(f"window must be a positive number of frames, got {options.window}")

    def check_training(self, options: Options, steps: int, n_envs: int) -> None:
        if options.window < n_envs:
            raise ValueError(
                f"the online hSFA's window must hold a frame per environment ({n_envs}), got "
                f"{options.window}"
            )
        if steps < options.refit_at[0]:
            raise ValueError(
                f"a training of {steps:,} steps ends before the online hSFA's first fit at step "
                f"{options.refit_at[0]:,}: train longer or fit earlier (refit_at)"
            )

    def precomputed(self, options: Options) -> bool:
        return True  # the features and fits run in this process, beside rendering workers

    def wrap_env(self, env: VecEnv, options: Options, **kwargs: Any) -> VecEnv:
        if find_online(env) is not None:
            return env
        device = get_device(kwargs.pop("device", "auto"))
        return OnlineHSFAVecEnv(
            env, options.refit_at, options.window, options.align, device=device, **kwargs
        )

    def policy(self, options: Options) -> tuple[str, dict[str, Any]]:
        return "MlpPolicy", {}

    def feature_bound(self, options: Options, feature_model: Path) -> float | None:
        return HSFA.paper().clip  # the online hSFA is the paper's network

    def callbacks(self, env: VecEnv) -> list[BaseCallback]:
        return [OnlineHSFALogger()]

    def checkpoint_state(self, env: VecEnv, folder: Path) -> Callable[[], None] | None:
        return partial(find_online(env).save_state, folder)

    def restore(self, env: VecEnv, folder: Path, steps: int) -> None:
        online = find_online(env)
        online.load_state(folder)
        if online.steps != steps:
            raise ValueError(
                f"{folder}: the online hSFA's state is from step {online.steps:,} but the "
                f"checkpoint from step {steps:,} (the run was stopped while it saved them); "
                "continue is not possible: start the run afresh in another --run-dir"
            )

    def agent_extractor(self, options: Options) -> type | None:
        return HSFAExtractor

    def pixel_agent(self, model: PPO, env: VecEnv, options: Options, feature_model: Path) -> PPO:
        online = find_online(env)
        online.save_state(feature_model.parent)  # before the checkpoint, as it is saved with it
        online.hsfa.save(feature_model)
        return pixel_agent(model, online.venv.observation_space, feature_model, HSFAExtractor)

    def checkpoint_wrap(
        self, options: Options, folder: Path, steps: int, feature_model: Callable[[], Path],
        device: torch.device | str,
    ) -> EnvWrap | None:  # fmt: skip
        model = saved_online_hsfa(folder, steps)  # the hSFA saved beside that checkpoint
        return partial(FeatureVecEnv, extractor_class=HSFAExtractor, device=device, model=model)


class SlownessRecipe(Recipe):
    """NatureCNN trained with PPO plus a slowness loss on its features (:class:`SlownessPPO`)."""

    name = "naturecnn-slow"
    options_class = SlownessOptions
    algorithm = SlownessPPO

    def algorithm_kwargs(self, options: Options) -> dict[str, Any]:
        return {"slowness_coef": options.slowness_coef, "slowness_head": options.slowness_head}


#: the built-in kinds, in the paper's row order, then those that need no dataset
RECIPES: dict[str, Recipe] = {}


def register(recipe: Recipe) -> Recipe:
    """Add a kind (replacing one of its name); returns it."""
    if not isinstance(recipe, Recipe):
        raise TypeError(f"register takes an agents.Recipe, got {type(recipe).__name__}")
    RECIPES[recipe.name] = recipe
    return recipe


for _recipe in (
    HSFARecipe(),
    Recipe(),
    CustomCNNRecipe(),
    PCARecipe(),
    OnlineHSFARecipe(),
    SlownessRecipe(),
):
    register(_recipe)
