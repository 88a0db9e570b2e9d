import numpy as np
import pytest
from sklearn.metrics import confusion_matrix as sk_confusion
from sklearn.metrics import precision_recall_fscore_support

from scenelabel.errors import InvalidInputError
from scenelabel.eval.metrics import (
    confusion_matrix,
    evaluate_labels,
    macro_precision_recall,
    per_class_precision_recall,
    weighted_prf,
)


@pytest.fixture
def labels():
    rng = np.random.default_rng(3)
    y_true = rng.integers(0, 5, size=400)
    y_pred = np.where(rng.random(400) < 0.6, y_true, rng.integers(0, 6, size=400))
    y_pred[y_pred == 4] = 1  # class 4 is never predicted: precision 0/0
    return y_true, y_pred


def test_confusion_matches_sklearn(labels):
    y_true, y_pred = labels
    cm = confusion_matrix(y_true, y_pred, 6)
    assert cm.dtype == np.int64 and cm.shape == (6, 6)
    np.testing.assert_array_equal(cm, sk_confusion(y_true, y_pred, labels=range(6)))


def test_per_class_matches_sklearn_with_nan_for_zero_division(labels):
    y_true, y_pred = labels
    p, r, f, s = per_class_precision_recall(y_true, y_pred, 6)
    sp, sr, sf, ss = precision_recall_fscore_support(y_true, y_pred, labels=range(6), zero_division=np.nan)
    np.testing.assert_allclose(p, sp, equal_nan=True)
    np.testing.assert_allclose(r, sr, equal_nan=True)
    np.testing.assert_array_equal(s, ss)
    assert np.isnan(p[4]) and np.isnan(r[5])  # never predicted / never true
    ok = ~np.isnan(p) & ~np.isnan(r)
    np.testing.assert_allclose(f[ok], sf[ok])


def test_weighted_matches_sklearn_and_f_is_harmonic_mean(labels):
    y_true, y_pred = labels
    P, R, F = weighted_prf(y_true, y_pred, 6)
    sp, sr, _, _ = precision_recall_fscore_support(y_true, y_pred, average="weighted", zero_division=0)
    assert P == pytest.approx(sp) and R == pytest.approx(sr)
    assert R == pytest.approx(np.mean(y_true == y_pred))  # weighted recall is accuracy
    assert F == pytest.approx(2 * P * R / (P + R))


def test_macro_matches_sklearn(labels):
    y_true, y_pred = labels
    P, R = macro_precision_recall(y_true, y_pred, 6)
    sp, sr, _, _ = precision_recall_fscore_support(y_true, y_pred, average="macro", zero_division=0)
    assert (P, R) == (pytest.approx(sp), pytest.approx(sr))
    P2, R2 = macro_precision_recall(y_true, y_pred, 6, classes=[0, 1, 2])
    sp2, sr2, _, _ = precision_recall_fscore_support(y_true, y_pred, labels=[0, 1, 2], average="macro", zero_division=0)
    assert (P2, R2) == (pytest.approx(sp2), pytest.approx(sr2))


def test_all_zero_control_reproduces_the_papers_convention():
    # Table 1: always predicting class 0 gives P = share^2, R = share (office share 38.99 %).
    share = 0.3899
    n = 10000
    y_true = np.where(np.arange(n) < round(share * n), 0, 1 + np.arange(n) % 17)
    P, R, F = weighted_prf(y_true, np.zeros(n, dtype=int), 18)
    assert 100 * P == pytest.approx(15.20, abs=0.01)
    assert 100 * R == pytest.approx(38.99, abs=0.01)
    assert 100 * F == pytest.approx(21.87, abs=0.01)


def test_paper_table6_f_from_p_and_r():
    # The paper's F values are the harmonic mean of its weighted P and R.
    for p, r, f in [(59.59, 56.41, 57.95), (56.83, 58.47, 57.64), (15.64, 5.23, 7.84)]:
        assert 2 * p * r / (p + r) == pytest.approx(f, abs=0.01)


def test_report_fields_and_dict(labels):
    y_true, y_pred = labels
    names = [f"c{i}" for i in range(6)]
    report = evaluate_labels(y_true, y_pred, names)
    assert report.weighted_f == pytest.approx(weighted_prf(y_true, y_pred, 6)[2])
    assert report.accuracy == pytest.approx(np.mean(y_true == y_pred))
    d = report.to_dict()
    assert d["names"] == names and d["per_class"]["precision"][4] is None
    assert np.array_equal(np.array(d["confusion"]), report.confusion)


def test_bad_labels_are_refused():
    with pytest.raises(InvalidInputError):
        confusion_matrix([0, 1, 7], [0, 1, 1], 3)
    with pytest.raises(InvalidInputError):
        confusion_matrix([0, 1], [0], 3)
