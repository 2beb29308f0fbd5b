"""torch_sfa: slow feature analysis and hierarchical SFA as PyTorch modules."""

from .expansion import QuadraticExpansion, expanded_features
from .finetune import FinetuneResult, finetune, paired_slowness, whitened_slowness
from .hsfa import HSFA, PAPER_FEATURES
from .layer import HSFALayer, LayerConfig
from .loss import slowness_loss
from .metrics import delta_values
from .online import VideoWindow, orthogonal_alignment
from .pca import PrincipalComponents
from .receptive_field import output_grid, receptive_field
from .sfa import NotFittedError, SlowFeatureAnalysis, default_rank_tol, solve_sfa
from .statistics import SlownessStatistics

__all__ = [
    "FinetuneResult",
    "HSFA",
    "HSFALayer",
    "PAPER_FEATURES",
    "LayerConfig",
    "NotFittedError",
    "PrincipalComponents",
    "QuadraticExpansion",
    "SlowFeatureAnalysis",
    "SlownessStatistics",
    "VideoWindow",
    "default_rank_tol",
    "delta_values",
    "expanded_features",
    "finetune",
    "orthogonal_alignment",
    "output_grid",
    "paired_slowness",
    "receptive_field",
    "slowness_loss",
    "solve_sfa",
    "whitened_slowness",
]
