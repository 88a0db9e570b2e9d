import numpy as np
import pytest
from sklearn.utils.estimator_checks import parametrize_with_checks

from scenelabel.errors import InvalidInputError, ModelFileError
from scenelabel.features.bow import BagOfWords, fit_transform_bags


def _bags(seed=0):
    rng = np.random.default_rng(seed)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    bags = []
    for counts in ([5, 0, 1], [0, 3, 3], [2, 2, 2], [0, 0, 0]):
        rows = [centres[w] + rng.normal(0, 0.1, (c, 2)) for w, c in enumerate(counts)]
        bags.append(np.concatenate(rows))
    return bags


def test_histograms_count_words_per_bag():
    bags = _bags()
    bow = BagOfWords(n_clusters=3, random_state=0).fit(bags)
    hist = bow.transform(bags)
    assert hist.shape == (4, 3) and hist.dtype == np.float64
    np.testing.assert_array_equal(hist.sum(axis=1), [6, 6, 6, 0])  # empty bag: zero histogram
    # the words are the three centres, in some order: map them back
    order = np.argmin(np.linalg.norm(bow.cluster_centers_[:, None] - [[0, 0], [10, 0], [0, 10]], axis=2), axis=1)
    back = np.zeros_like(hist)
    back[:, order] = hist
    np.testing.assert_array_equal(back, [[5, 0, 1], [0, 3, 3], [2, 2, 2], [0, 0, 0]])
    # a 2D array is one descriptor per row: one-hot codes
    np.testing.assert_array_equal(bow.transform(np.concatenate(bags)).sum(axis=1), 1)


def test_sample_fraction_and_errors():
    rng = np.random.default_rng(1)
    many = [rng.normal(size=(200, 4)) for _ in range(5)]
    bow = BagOfWords(n_clusters=10, sample_fraction=0.1, random_state=0).fit(many)
    assert bow.cluster_centers_.shape == (10, 4)
    with pytest.raises(ValueError, match="n_clusters"):
        BagOfWords(n_clusters=50).fit([rng.normal(size=(10, 4))])
    with pytest.raises(InvalidInputError):
        BagOfWords(n_clusters=2).fit([np.zeros((3, 4)), np.zeros((3, 5))])
    with pytest.raises(ValueError, match="features"):
        bow.transform([np.zeros((2, 5))])


def test_fit_on_training_bags_only():
    bags = _bags()
    hist = fit_transform_bags(BagOfWords(n_clusters=3, random_state=0), bags[:3], bags)
    assert hist.shape == (4, 3)


def test_save_and_load_round_trip(tmp_path):
    bags = _bags()
    bow = BagOfWords(n_clusters=3, random_state=np.random.RandomState(0)).fit(bags)
    bow.save(tmp_path / "codebook")
    again = BagOfWords.load(tmp_path / "codebook")
    assert again.n_clusters == 3 and again.random_state is None
    np.testing.assert_array_equal(again.transform(bags), bow.transform(bags))
    with pytest.raises(ModelFileError):
        BagOfWords.load(tmp_path / "missing")


@parametrize_with_checks([BagOfWords(n_clusters=3, random_state=0)])
def test_sklearn_compatible(estimator, check):
    check(estimator)
