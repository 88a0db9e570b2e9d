import numpy as np
import pytest

from scenelabel._param_validation import Integer, ListOf, Options, OrNone, Real, check_params
from scenelabel.errors import InvalidInputError


@pytest.mark.parametrize(
    ("constraint", "good", "bad"),
    [
        (Integer(1), [1, 7, np.int64(3), np.uint8(2)], [0, -1, 2.0, 2.5, True, np.bool_(True), "3", None]),
        (Integer(0), [0, 5], [-1, False]),
        (Real(low=0), [0, 0.5, np.float32(2), 3], [-0.1, float("nan"), float("inf"), True, "0.1", None]),
        (Real(low=0, high=1, low_open=True), [1, 0.5, 1e-9], [0, 0.0, 1.5, float("nan")]),
        (Options({"a", "b"}), ["a", "b"], ["c", None, 1]),
        (OrNone(Integer(1)), [None, 4], [0, "x"]),
        (ListOf(Integer(1), length=2), [(1, 2), [3, 4], np.array([5, 6])], [(1,), (1, 2, 3), (0, 1), (1, 2.0), "12", 12, np.ones((2, 2), int)]),
        (ListOf(Integer(1)), [(1,), (1, 2, 3)], [(), [], (1, 0)]),
    ],
)
def test_constraints_accept_and_refuse(constraint, good, bad):
    assert all(constraint.accepts(v) for v in good)
    assert not any(constraint.accepts(v) for v in bad)


def test_messages_name_owner_parameter_rule_and_value():
    rules = {"n": Integer(1), "levels": ListOf(Integer(1)), "pair": ListOf(Integer(1), length=2, meaning="(layer 1, layer 2)")}
    check_params({"n": 3, "levels": (1, 2), "pair": (4, 5), "unchecked": object()}, rules)
    with pytest.raises(InvalidInputError, match=r"^KSVD n must be a positive integer, got 0$"):
        check_params({"n": 0, "levels": (1,), "pair": (1, 1)}, rules, owner="KSVD")
    with pytest.raises(InvalidInputError, match=r"^levels must be one or more positive integers, got \(\)$"):
        check_params({"n": 1, "levels": (), "pair": (1, 1)}, rules)
    with pytest.raises(InvalidInputError, match=r"pair must be two positive integers \(layer 1, layer 2\), got \(8,\)"):
        check_params({"n": 1, "levels": (1,), "pair": (8,)}, rules)
    with pytest.raises(InvalidInputError, match=r"tol must be a number in \(0, 1\], got 2"):
        check_params({"tol": 2}, {"tol": Real(low=0, high=1, low_open=True)})
    with pytest.raises(InvalidInputError, match=r"backend must be one of 'auto', 'numba' or None, got 'fortran'"):
        check_params({"backend": "fortran"}, {"backend": OrNone(Options({"numba", "auto"}))})
