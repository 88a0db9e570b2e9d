"""Bag of words: a k-means codebook of local descriptors and per-segment word histograms.

The segment paper's unsupervised feature learning (section 3): pool the descriptors of every
segment, cluster them with k-means into K words (K = 50; 50, 100 and 200 tried for 3D SIFT), and
describe each segment by the histogram of its descriptors' nearest words. For 3D SIFT the
clustering uses a random 10 % of the descriptors.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.cluster import KMeans, MiniBatchKMeans
from sklearn.metrics import pairwise_distances_argmin
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_array, check_is_fitted, validate_data

from scenelabel.errors import InvalidInputError
from scenelabel.io.modelfile import load_model, save_model
from scenelabel.schema import Int, Num, Obj, Optional, Str

MODEL_KIND = "BagOfWords"
MODEL_VERSION = 1


def _kmeans(n_clusters: int, max_iter: int, seed: int) -> KMeans:
    return KMeans(n_clusters=n_clusters, n_init=1, max_iter=max_iter, random_state=seed)


def _minibatch(n_clusters: int, max_iter: int, seed: int) -> MiniBatchKMeans:
    return MiniBatchKMeans(n_clusters=n_clusters, n_init=3, max_iter=max_iter, batch_size=2048, random_state=seed)


# Clustering strategies: full Lloyd k-means (the paper's "until convergence") or mini-batches.
CLUSTERERS: dict[str, Callable[[int, int, int], BaseEstimator]] = {"kmeans": _kmeans, "minibatch": _minibatch}

# The saved parameters of a codebook, checked before it is rebuilt from them.
PARAMS_SCHEMA = Obj(
    {
        "n_clusters": Int(1, 1 << 24),
        "sample_fraction": Num(0.0, 1.0),
        "algorithm": Str(choices=tuple(CLUSTERERS)),
        "max_iter": Int(1, 1 << 30),
        "random_state": Optional(Int()),
    }
)


def _is_bags(X) -> bool:
    """Whether X is a sequence of per-segment descriptor arrays rather than one 2D array."""
    return isinstance(X, (list, tuple)) and len(X) > 0 and all(isinstance(b, np.ndarray) and b.ndim == 2 for b in X)


class BagOfWords(TransformerMixin, BaseEstimator):
    """k-means codebook of descriptors; transforms bags of descriptors into word histograms.

    Parameters
    ----------
    n_clusters : int, default 50
        Codebook size K (the paper's 50).
    sample_fraction : float, default 1.0
        Fraction of the pooled descriptors, drawn uniformly at random, that k-means sees (the
        paper uses 0.1 for 3D SIFT, all of them for 2D SIFT). At least ``n_clusters`` are kept.
    algorithm : {"kmeans", "minibatch"}, default "kmeans"
        Lloyd's k-means run to convergence, or mini-batch k-means for very many descriptors.
    max_iter : int, default 300
    random_state : int, RandomState or None
        The sample and the k-means initialisation.

    Attributes
    ----------
    cluster_centers_ : ndarray, shape (n_clusters, d), float64
        The words.
    n_features_in_ : int
        Descriptor length d.
    n_iter_ : int
        k-means iterations run.

    Notes
    -----
    ``fit`` and ``transform`` take either a list of per-segment arrays of shape (m_i, d) (a
    segment without descriptors is an array of shape (0, d)) or one 2D array of shape (n, d).
    In the list form ``transform`` returns one histogram of word counts per segment, as the
    paper ("the number of SIFT descriptors closest to each of the 50 cluster centroids"); a 2D
    array is a bag of one descriptor per row, so each row's histogram is the one-hot code of
    its word.
    """

    def __init__(
        self,
        *,
        n_clusters: int = 50,
        sample_fraction: float = 1.0,
        algorithm: str = "kmeans",
        max_iter: int = 300,
        random_state=None,
    ):
        self.n_clusters = n_clusters
        self.sample_fraction = sample_fraction
        self.algorithm = algorithm
        self.max_iter = max_iter
        self.random_state = random_state

    def _bags(self, X, *, reset: bool) -> tuple[np.ndarray, np.ndarray]:
        """Stacked descriptors (n, d) float64 and the bag index of each row."""
        if _is_bags(X):
            widths = {b.shape[1] for b in X}
            if len(widths) != 1:
                raise InvalidInputError(f"descriptor arrays have different lengths {sorted(widths)}")
            stacked = np.concatenate([check_array(b, ensure_min_samples=0, dtype=np.float64) for b in X])
            if reset:
                self.n_features_in_ = stacked.shape[1]
            elif stacked.shape[1] != self.n_features_in_:
                raise ValueError(
                    f"X has {stacked.shape[1]} features, but BagOfWords is expecting "
                    f"{self.n_features_in_} features as input"
                )
            owner = np.repeat(np.arange(len(X)), [len(b) for b in X])
            return stacked, owner
        stacked = validate_data(self, X, dtype=np.float64, reset=reset)
        return stacked, np.arange(len(stacked))

    def fit(self, X, y=None):
        """Learn the codebook from pooled descriptors (``y`` is ignored)."""
        descriptors, _ = self._bags(X, reset=True)
        if self.algorithm not in CLUSTERERS:
            raise ValueError(f"unknown algorithm {self.algorithm!r}; known: {', '.join(CLUSTERERS)}")
        if not 0 < self.sample_fraction <= 1:
            raise ValueError(f"sample_fraction must lie in (0, 1], got {self.sample_fraction}")
        n = len(descriptors)
        if n < self.n_clusters:
            raise ValueError(
                f"n_samples={n} descriptors cannot make {self.n_clusters} words (n_clusters); "
                "give more segments or fewer words"
            )
        rng = check_random_state(self.random_state)
        keep = min(n, max(self.n_clusters, math.ceil(self.sample_fraction * n)))
        sample = descriptors if keep == n else descriptors[rng.choice(n, size=keep, replace=False)]
        seed = int(rng.randint(np.iinfo(np.int32).max))
        clusterer = CLUSTERERS[self.algorithm](self.n_clusters, self.max_iter, seed).fit(sample)
        self.cluster_centers_ = clusterer.cluster_centers_.astype(np.float64)
        self.n_iter_ = int(clusterer.n_iter_)
        return self

    def transform(self, X) -> np.ndarray:
        """Word histograms, shape (n_bags, n_clusters), float64 counts."""
        check_is_fitted(self)
        descriptors, owner = self._bags(X, reset=False)
        n_bags = len(X) if _is_bags(X) else len(descriptors)
        hist = np.zeros((n_bags, len(self.cluster_centers_)), dtype=np.float64)
        if len(descriptors):
            words = pairwise_distances_argmin(descriptors, self.cluster_centers_)
            np.add.at(hist, (owner, words), 1.0)
        return hist

    def save(self, path: str | os.PathLike) -> Path:
        """Write the fitted codebook as a model folder (JSON manifest + ``.npz``)."""
        check_is_fitted(self)
        params = self.get_params()
        if not isinstance(params["random_state"], (int, type(None))):
            params["random_state"] = None  # a RandomState object is not data
        return save_model(
            path,
            kind=MODEL_KIND,
            kind_version=MODEL_VERSION,
            params=params,
            arrays={"cluster_centers": self.cluster_centers_},
        )

    @classmethod
    def load(cls, path: str | os.PathLike) -> "BagOfWords":
        """Read a codebook written by :meth:`save`."""
        model = load_model(path, kind=MODEL_KIND, max_kind_version=MODEL_VERSION, params_schema=PARAMS_SCHEMA)
        bow = cls(**model.params)
        bow.cluster_centers_ = model.array("cluster_centers", (bow.n_clusters, None), np.float64)
        if len(model.arrays) != 1:
            raise model.error(f"arrays {sorted(model.arrays)}, expected only 'cluster_centers'")
        bow.n_features_in_ = bow.cluster_centers_.shape[1]
        bow.n_iter_ = 0  # not recorded: a loaded codebook is only used to transform
        return bow


def fit_transform_bags(bow: BagOfWords, train: Sequence[np.ndarray], every: Sequence[np.ndarray]) -> np.ndarray:
    """Fit ``bow`` on the training bags only, then histogram every bag (no test leakage)."""
    return bow.fit(list(train)).transform(list(every))
