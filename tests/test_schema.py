import numpy as np
import pytest

from scenelabel.errors import InvalidInputError
from scenelabel.schema import Int, List, Num, Obj, Optional, SchemaError, Str


def _accepts(schema, value) -> bool:
    try:
        schema.check(value, "x")
    except SchemaError:
        return False
    return True


@pytest.mark.parametrize(
    ("schema", "good", "bad"),
    [
        (Int(1), [1, 7, np.int64(3), np.uint8(2)], [0, -1, 2.0, True, np.bool_(True), "3", None]),
        (Int(0, 5), [0, 5, np.int32(4)], [-1, 6, False]),
        (Num(0.0), [0, 0.5, np.float32(2), np.int64(3)], [-0.1, float("nan"), float("inf"), True, "0.1", None]),
        (Num(0.0, 1.0, lo_open=True), [1, 0.5, 1e-9], [0, 0.0, 1.5]),
        (List(Int(1), 2, 2), [(1, 2), [3, 4], (np.int64(5), 6)], [(1,), (1, 2, 3), (0, 1), (1, 2.0), "12", 12]),
        (Optional(Int(1)), [None, 4], [0, "x"]),
    ],
)
def test_numbers_may_be_numpy_scalars_and_lists_tuples(schema, good, bad):
    assert all(_accepts(schema, v) for v in good)
    assert not any(_accepts(schema, v) for v in bad)


def test_estimator_parameters_are_checked_by_name():
    rules = Obj({"n": Int(1), "tol": Num(0.0, 1.0, lo_open=True), "init": Str(choices=("dct", "random"))}, extra=True)
    rules.check({"n": 3, "tol": 0.5, "init": "dct", "unchecked": object()}, "KSVD")
    with pytest.raises(InvalidInputError, match=r"^KSVD.n: expected a positive integer, got 0$"):
        rules.check({"n": 0, "tol": 0.5, "init": "dct"}, "KSVD")
    with pytest.raises(SchemaError, match=r"^KSVD.tol: expected a finite number in \(0.0, 1.0\], got 0$"):
        rules.check({"n": 1, "tol": 0, "init": "dct"}, "KSVD")
    with pytest.raises(SchemaError, match=r"KSVD.init: expected one of 'dct', 'random', got 'pca'"):
        rules.check({"n": 1, "tol": 1, "init": "pca"}, "KSVD")


def test_an_integer_past_float_range_is_refused_not_crashed():
    # JSON allows integers of any length; the fuzzing of model manifests found 10**400 for a
    # number field raising OverflowError from math.isfinite.
    with pytest.raises(SchemaError, match="finite number"):
        Num(0.0).check(10**400, "manifest.params.x")
