"""agents: Stable-Baselines3 features extractors and PPO glue for torch-sfa.

Extractors: :class:`HSFAExtractor` and :class:`PCAExtractor` (fitted offline, frozen),
:class:`CustomCNN` and SB3's own :class:`NatureCNN` (trained end to end). Without a dataset:
:class:`OnlineHSFAVecEnv` fits hSFA on the agent's own frames while it trains, and
:class:`SlownessPPO` trains NatureCNN with an auxiliary slowness loss.
:class:`FeatureVecEnv` is the fast path that computes frozen features once per step,
:class:`WorkerVecEnv` steps environments (and those features) in a few worker processes, and
:func:`pixel_agent` turns a policy trained on features into one self-contained pixel agent.
Each kind of extractor is a :class:`Recipe` (:data:`RECIPES`, :mod:`agents.recipes`), which
:func:`make_ppo` builds; the algorithm that trains it (PPO, sb3-contrib's RecurrentPPO) is
one of :data:`ALGORITHMS` (:mod:`agents.algorithms`).
"""

from stable_baselines3.common.torch_layers import NatureCNN

from .advantage import FlooredAdvantageBuffer
from .algorithms import (
    ALGORITHMS,
    DEFAULT_ALGORITHM,
    Algorithm,
    AlgorithmUnavailable,
    RecurrentStepper,
    Stepper,
    algorithm_named,
    algorithm_of,
    saved_algorithm,
)
from .callbacks import (
    HPARAM_METRICS,
    AtomicCheckpoint,
    GracefulStop,
    HParamsLogger,
    ProgressBar,
    StoppedNow,
    signals_held,
)
from .cnn import CustomCNN
from .diagnostics import ACTION_TAG, DIAGNOSTIC_TAGS, TrainingDiagnostics
from .extractors import N_FEATURES, FittedFeaturesExtractor, HSFAExtractor, PCAExtractor
from .feature_env import FeatureVecEnv
from .image_pca import ImagePCA
from .online import (
    DEFAULT_REFITS,
    DEFAULT_WINDOW,
    OnlineHSFALogger,
    OnlineHSFAVecEnv,
    saved_online_hsfa,
)
from .pixel_agent import pixel_agent
from .pixels import PixelInput
from .ppo import (
    ADAM_KWARGS,
    MULTI_ENV_PPO_KWARGS,
    PAPER_PPO_KWARGS,
    ROLLOUT_STEPS,
    Rollout,
    make_ppo,
)
from .recipes import (
    RECIPES,
    FittedOptions,
    FittedRecipe,
    HSFAOptions,
    OnlineOptions,
    Options,
    Recipe,
    SlownessOptions,
    register,
)
from .seeding import env_seeds, seed_envs
from .slowness_ppo import (
    DEFAULT_SLOWNESS_COEF,
    DEFAULT_SLOWNESS_HEAD,
    SlownessCnnPolicy,
    SlownessPPO,
)
from .worker_env import WorkerDiedError, WorkerVecEnv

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
    "RECIPES",
    "FittedOptions",
    "HSFAOptions",
    "FittedRecipe",
    "OnlineOptions",
    "Options",
    "Recipe",
    "SlownessOptions",
    "register",
    "ACTION_TAG",
    "DIAGNOSTIC_TAGS",
    "TrainingDiagnostics",
    "ADAM_KWARGS",
    "DEFAULT_REFITS",
    "DEFAULT_SLOWNESS_COEF",
    "DEFAULT_SLOWNESS_HEAD",
    "DEFAULT_WINDOW",
    "N_FEATURES",
    "MULTI_ENV_PPO_KWARGS",
    "PAPER_PPO_KWARGS",
    "ROLLOUT_STEPS",
    "AtomicCheckpoint",
    "HPARAM_METRICS",
    "HParamsLogger",
    "CustomCNN",
    "FeatureVecEnv",
    "FlooredAdvantageBuffer",
    "GracefulStop",
    "FittedFeaturesExtractor",
    "HSFAExtractor",
    "ImagePCA",
    "NatureCNN",
    "OnlineHSFALogger",
    "OnlineHSFAVecEnv",
    "PCAExtractor",
    "PixelInput",
    "ProgressBar",
    "Rollout",
    "SlownessCnnPolicy",
    "SlownessPPO",
    "StoppedNow",
    "WorkerDiedError",
    "WorkerVecEnv",
    "make_ppo",
    "env_seeds",
    "seed_envs",
    "pixel_agent",
    "saved_online_hsfa",
    "signals_held",
]
