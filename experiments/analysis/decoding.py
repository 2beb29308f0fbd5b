"""What a set of features says about the agent: heading and position read out by regression.

Pure functions on arrays (no environment, no model), so that they can be checked on synthetic
features with known answers. Both read-outs follow the paper's protocol: the regressions are
fitted on the first part of a time-ordered test set and evaluated on the rest, so neighbouring
(highly correlated) frames never fall on both sides of the split.

    heading = reconstruct_heading(features, headings)    # features (T, F), headings (T,)
    heading.mean_error_deg, heading.median_error_deg
    position = decode_position(features, positions)      # positions (T, 2)
    position.r2_linear, position.r2_knn, position.mean_error_knn
    room = decode_room(features, rooms)                  # rooms (T,): the room of each frame
    room.balanced_accuracy_linear, room.chance
    box = box_sensitivity(with_box, without, features)   # envs.box_views' pairs, test set
    box.ratio
    varies, deltas, whitened = feature_slowness(features, episode_starts)   # how slow they are
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from sklearn.linear_model import LinearRegression, LogisticRegression
from sklearn.metrics import r2_score, recall_score
from sklearn.neighbors import KNeighborsClassifier, KNeighborsRegressor
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from torch import Tensor

from torch_sfa import delta_values, whitened_slowness

__all__ = [
    "BoxSensitivity",
    "FIT_FRACTION",
    "KNN_NEIGHBORS",
    "HeadingReconstruction",
    "PositionDecoding",
    "RoomDecoding",
    "angular_error_deg",
    "box_sensitivity",
    "decode_position",
    "decode_room",
    "feature_slowness",
    "fewest_frames",
    "heading_feature_r2",
    "leading_components",
    "reconstruct_heading",
    "split_index",
]

#: share of a test set's leading frames the read-outs are fitted on (the paper: half)
FIT_FRACTION = 0.5
#: neighbours of the kNN read-outs
KNN_NEIGHBORS = 10


def split_index(n: int, fit_fraction: float = FIT_FRACTION) -> int:
    """Number of leading rows of an ``n``-row time series used for fitting.

    Raises:
        ValueError: ``fit_fraction`` is not in (0, 1), or either part would hold fewer than
            two rows.
    """
    if not 0.0 < fit_fraction < 1.0:
        raise ValueError(f"fit_fraction must be in (0, 1), got {fit_fraction}")
    cut = int(round(n * fit_fraction))
    if cut < 2 or n - cut < 2:
        raise ValueError(
            f"{n} rows are too few to split {fit_fraction:.0%} / {1 - fit_fraction:.0%}: "
            "each part needs at least 2"
        )
    return cut


def fewest_frames(n_features: int, k: int = KNN_NEIGHBORS) -> int:
    """The fewest test frames the read-outs of ``n_features`` features take: their fitting
    half needs more rows than a linear read-out has coefficients (F + 1), and k neighbours."""
    return 2 * max(n_features + 2, k, 2)


def leading_components(values: np.ndarray, fit_rows: int, n: int) -> np.ndarray:
    """(T, D) values projected on the ``n`` leading principal directions of their first
    ``fit_rows`` rows (centred on those rows' mean): (T, min(n, D, fit_rows)), for a read-out
    of a layer with more values than its fitting rows determine. An SVD of the fitting rows,
    so D may be large."""
    fit = torch.as_tensor(values[:fit_rows], dtype=torch.float64)
    mean = fit.mean(0)
    _, _, vh = torch.linalg.svd(fit - mean, full_matrices=False)
    directions = vh[: min(n, vh.shape[0])]
    return ((torch.as_tensor(values, dtype=torch.float64) - mean) @ directions.T).numpy()


def _check_fit_rows(cut: int, n_features: int, k: int | None) -> None:
    """ValueError unless ``cut`` fitting rows determine a linear read-out and k neighbours."""
    if k is not None and not 1 <= k <= cut:
        raise ValueError(f"k must be between 1 and the {cut} fitting rows, got {k}")
    if cut < n_features + 2:
        raise ValueError(
            f"{cut} fitting rows are too few for a linear read-out of {n_features} features "
            f"(it has {n_features + 1} coefficients): give at least "
            f"{fewest_frames(n_features, k or 2)} test frames"
        )


def angular_error_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Absolute difference of two angles in radians, wrapped to [0, 180] degrees."""
    d = np.mod(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64), 2 * np.pi)
    return np.degrees(np.minimum(d, 2 * np.pi - d))


def _check(features: np.ndarray, target: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    features = np.asarray(features, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if features.ndim != 2:
        raise ValueError(f"features must be (T, F), got shape {features.shape}")
    if len(target) != len(features):
        raise ValueError(
            f"{what} has {len(target)} rows but features have {len(features)}; "
            "they must come from the same frames"
        )
    if not (np.isfinite(features).all() and np.isfinite(target).all()):
        raise ValueError(f"features or {what} contain NaN or inf")
    return features, target


@dataclass(frozen=True)
class HeadingReconstruction:
    """Heading read out linearly from features, on the evaluation part of the data.

    Attributes:
        true: (M,) the true headings in [0, 2 pi).
        predicted: (M,) the reconstructed headings in [0, 2 pi).
        errors_deg: (M,) absolute angular errors in degrees, in [0, 180].
        n_fit: rows the two regressions were fitted on.
    """

    true: np.ndarray
    predicted: np.ndarray
    errors_deg: np.ndarray
    n_fit: int

    @property
    def mean_error_deg(self) -> float:
        return float(self.errors_deg.mean())

    @property
    def median_error_deg(self) -> float:
        return float(np.median(self.errors_deg))


def _knn(k: int):
    """kNN regression on features standardised with the fitting rows' mean and std."""
    return make_pipeline(StandardScaler(), KNeighborsRegressor(n_neighbors=k))


def reconstruct_heading(
    features: np.ndarray,
    headings: np.ndarray,
    fit_fraction: float = FIT_FRACTION,
    k: int | None = None,
) -> HeadingReconstruction:
    """Fit sin and cos of the heading on the first rows, evaluate on the rest.

    As in the paper: two linear regressions from all features to sin(phi - pi) and
    cos(phi - pi); the heading is their atan2, shifted back by pi. A circular variable has to be
    regressed through its sine and cosine, which (unlike phi itself) have no jump at 2 pi.

    Args:
        features: (T, F) features of a time-ordered test set.
        headings: (T,) headings in radians.
        fit_fraction: share of leading rows to fit on (the paper: half).
        k: None for the paper's linear regressions; a number of neighbours for a kNN
            regressor instead, which shows how much heading information a linear read-out
            leaves unused.
    """
    features, headings = _check(features, headings, "headings")
    cut = split_index(len(features), fit_fraction)
    _check_fit_rows(cut, features.shape[1] if k is None else 0, k)
    shifted = headings - np.pi
    targets = np.stack([np.sin(shifted), np.cos(shifted)], axis=1)  # (T, 2)
    regression = LinearRegression() if k is None else _knn(k)
    regression.fit(features[:cut], targets[:cut])
    sin_cos = regression.predict(features[cut:])
    predicted = np.mod(np.arctan2(sin_cos[:, 0], sin_cos[:, 1]) + np.pi, 2 * np.pi)
    true = np.mod(headings[cut:], 2 * np.pi)
    return HeadingReconstruction(true, predicted, angular_error_deg(predicted, true), cut)


def heading_feature_r2(features: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """(F,) how much of each feature's variance sin and cos of the heading explain (R^2).

    A feature that depends on the heading alone as a*sin + b*cos scores 1; one that ignores the
    heading, or is constant, scores 0. Used to pick the feature shown split by heading.
    """
    features, headings = _check(features, headings, "headings")
    basis = np.stack([np.sin(headings), np.cos(headings)], axis=1)
    fitted = LinearRegression().fit(basis, features).predict(basis)
    residual = ((features - fitted) ** 2).sum(0)
    total = ((features - features.mean(0)) ** 2).sum(0)
    varies = np.ptp(features, axis=0) > 0
    return np.where(varies, 1.0 - residual / np.where(varies, total, 1.0), 0.0)


@dataclass(frozen=True)
class PositionDecoding:
    """Position (x, z) decoded from features, scored on the evaluation part of the data.

    Attributes:
        r2_linear, r2_knn: coefficient of determination of a linear map and of k-nearest
            neighbours, averaged over x and z (1 is perfect, 0 is no better than the mean).
        mean_error_linear, mean_error_knn: mean Euclidean position error in world units.
        mean_error_constant: the same for always guessing the fitting rows' mean position,
            the error of features that carry no position information.
        predicted_linear, predicted_knn: (M, 2) the decoded positions.
        k: neighbours of the kNN regressor.
        n_fit: rows the decoders were fitted on.
    """

    r2_linear: float
    r2_knn: float
    mean_error_linear: float
    mean_error_knn: float
    mean_error_constant: float
    predicted_linear: np.ndarray
    predicted_knn: np.ndarray
    k: int
    n_fit: int


def decode_position(
    features: np.ndarray,
    positions: np.ndarray,
    fit_fraction: float = FIT_FRACTION,
    k: int = KNN_NEIGHBORS,
) -> PositionDecoding:
    """Fit linear and kNN position decoders on the first rows, evaluate on the rest.

    The kNN regressor measures distances on features standardised with the fitting rows'
    mean and standard deviation, so that no feature dominates by its scale alone.

    Args:
        features: (T, F) features of a time-ordered test set.
        positions: (T, 2) agent positions (x, z).
        fit_fraction: share of leading rows to fit on.
        k: neighbours of the kNN regressor.
    """
    features, positions = _check(features, positions, "positions")
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"positions must be (T, 2) (x, z), got shape {positions.shape}")
    cut = split_index(len(features), fit_fraction)
    _check_fit_rows(cut, features.shape[1], k)
    fit_x, fit_y, eval_x, eval_y = features[:cut], positions[:cut], features[cut:], positions[cut:]
    linear = LinearRegression().fit(fit_x, fit_y).predict(eval_x)
    knn_predicted = _knn(k).fit(fit_x, fit_y).predict(eval_x)
    return PositionDecoding(
        r2_linear=float(r2_score(eval_y, linear)),
        r2_knn=float(r2_score(eval_y, knn_predicted)),
        mean_error_linear=float(np.linalg.norm(linear - eval_y, axis=1).mean()),
        mean_error_knn=float(np.linalg.norm(knn_predicted - eval_y, axis=1).mean()),
        mean_error_constant=float(np.linalg.norm(fit_y.mean(0) - eval_y, axis=1).mean()),
        predicted_linear=linear,
        predicted_knn=knn_predicted,
        k=k,
        n_fit=cut,
    )


@dataclass(frozen=True)
class RoomDecoding:
    """The room of each frame read out from features, scored on the evaluation part.

    Attributes:
        balanced_accuracy_linear, balanced_accuracy_knn: the mean over rooms of the share of
            a room's evaluation frames read out as that room, by logistic regression and by
            k-nearest neighbours (1 is perfect; ``chance`` for features that say nothing).
        chance: 1 / the number of rooms scored.
        recall_linear: (R,) the share of each room's evaluation frames the logistic
            regression names right.
        rooms: (R,) the rooms scored, in increasing order.
        frames: (R,) frames of each, fitting and evaluation parts together.
        k: neighbours of the kNN classifier.
        n_fit: rows the classifiers were fitted on (of the rooms scored).
    """

    balanced_accuracy_linear: float
    balanced_accuracy_knn: float
    chance: float
    recall_linear: np.ndarray
    rooms: np.ndarray
    frames: np.ndarray
    k: int
    n_fit: int


def decode_room(
    features: np.ndarray,
    rooms: np.ndarray,
    fit_fraction: float = FIT_FRACTION,
    k: int = KNN_NEIGHBORS,
) -> RoomDecoding:
    """Fit linear (logistic) and kNN room classifiers on the first rows, score the rest.

    Balanced accuracy, because a random walk spends unequal time in the rooms (on WallGap
    nearly all of it on the side it starts on), so that plain accuracy would reward always
    naming the most visited room. Frames outside every room (-1) and rooms with fewer than
    ``k`` fitting frames (such as the short passages Miniworld adds between rooms) or no
    evaluation frames are left out of both parts.

    Args:
        features: (T, F) features of a time-ordered test set.
        rooms: (T,) the room of each frame (as from ``envs.room_index``).
        fit_fraction: share of leading rows to fit on.
        k: neighbours of the kNN classifier.

    Raises:
        ValueError: as :func:`decode_position`, or fewer than two rooms are left to score.
    """
    features, rooms = _check(features, rooms, "rooms")
    cut = split_index(len(features), fit_fraction)
    _check_fit_rows(cut, features.shape[1], k)
    named, counts = np.unique(rooms[:cut][rooms[:cut] >= 0], return_counts=True)
    scored = np.intersect1d(named[counts >= k], rooms[cut:]).astype(np.int64)
    kept = np.isin(rooms, scored)
    fit, held = kept[:cut], kept[cut:]
    if len(scored) < 2:
        fitting, evaluated = _frames_by_room(rooms[:cut]), _frames_by_room(rooms[cut:])
        raise ValueError(
            f"a room read-out needs two rooms with {k} fitting frames and evaluation frames; "
            f"the test set's fitting part has {fitting}, its evaluation part {evaluated}: "
            "collect a longer test set that visits more rooms"
        )
    fit_x, fit_y = features[:cut][fit], rooms[:cut][fit].astype(np.int64)
    eval_x, eval_y = features[cut:][held], rooms[cut:][held].astype(np.int64)
    logistic = make_pipeline(StandardScaler(), LogisticRegression(max_iter=1000))
    knn = make_pipeline(StandardScaler(), KNeighborsClassifier(n_neighbors=k))
    recall_linear = _recall(eval_y, logistic.fit(fit_x, fit_y).predict(eval_x), scored)
    return RoomDecoding(
        balanced_accuracy_linear=float(recall_linear.mean()),
        balanced_accuracy_knn=float(
            _recall(eval_y, knn.fit(fit_x, fit_y).predict(eval_x), scored).mean()
        ),
        chance=1.0 / len(scored),
        recall_linear=recall_linear,
        rooms=scored,
        frames=np.array([int((rooms == r).sum()) for r in scored]),
        k=k,
        n_fit=int(fit.sum()),
    )


def _recall(true: np.ndarray, predicted: np.ndarray, rooms: np.ndarray) -> np.ndarray:
    """(R,) the share of each room's frames named right; its mean is the balanced accuracy."""
    return recall_score(true, predicted, labels=rooms, average=None, zero_division=0.0)


def _frames_by_room(rooms: np.ndarray) -> str:
    """ "room 0: 512, room 1: 3, off the floor: 2" for (T,) rooms (-1: on no room's floor)."""
    named, counts = np.unique(rooms.astype(np.int64), return_counts=True)
    described = [
        f"{'off the floor' if r < 0 else f'room {r}'}: {n:,}"
        for r, n in zip(named, counts, strict=True)
    ]
    return ", ".join(described) or "no frames"


@dataclass(frozen=True)
class BoxSensitivity:
    """How far the red box in view moves the features, against the layout's spread of them.

    Attributes:
        change: mean distance between the features of a view with the box and of the same
            pose without it.
        test_distance: mean distance between the features of two frames of the layout's test
            set drawn at random: how far apart its places and headings lie.
        ratio: ``change / test_distance`` (NaN when the test set's features are all equal):
            near 1 or above, the box moves the features as far as going elsewhere does.
        views: the pairs measured.
    """

    change: float
    test_distance: float
    ratio: float
    views: int


def box_sensitivity(
    with_box: np.ndarray,
    without: np.ndarray,
    test_features: np.ndarray,
    pairs: int = 10_000,
    seed: int = 0,
) -> BoxSensitivity:
    """Euclidean distances of (N, F) features of N views with the box from those of the same
    N poses without it, beside those of ``pairs`` random pairs of (T, F) test-set features
    (drawn with ``seed``)."""
    with_box, without = _check(with_box, without, "the features without the box")
    test_features = np.asarray(test_features, dtype=np.float64)
    if with_box.shape != without.shape or test_features.shape[1:] != with_box.shape[1:]:
        raise ValueError(
            f"need (N, F) features with and without the box and (T, F) test features, got "
            f"{with_box.shape}, {without.shape} and {test_features.shape}"
        )
    if len(test_features) < 2:
        raise ValueError(f"need at least 2 test frames, got {len(test_features)}")
    a, b = np.random.default_rng(seed).integers(0, len(test_features), size=(2, pairs))
    change = float(np.linalg.norm(with_box - without, axis=1).mean())
    spread = float(np.linalg.norm(test_features[a] - test_features[b], axis=1).mean())
    ratio = change / spread if spread > 0 else float("nan")
    return BoxSensitivity(change, spread, ratio, len(with_box))


def feature_slowness(
    features: np.ndarray, episode_starts: np.ndarray
) -> tuple[np.ndarray, Tensor, float | None]:
    """``(varies, deltas, whitened)`` of (T, F) features: which of the F vary, the delta
    values (F',) of the F' that do, and their whitened slowness (None when collinear)."""
    # a trained CNN's dead units are constant: slowness is measured on the features that vary
    varies = np.ptp(features, axis=0) > 0
    if not varies.any():
        raise ValueError(f"all {features.shape[1]} features are constant over the test frames")
    starts = torch.from_numpy(episode_starts)
    live = torch.from_numpy(features[:, varies])
    deltas = delta_values(live, starts)
    try:
        whitened: float | None = whitened_slowness(live, starts)
    except ValueError:  # collinear features: undefined
        whitened = None
    return varies, deltas, whitened
