"""The diagnostic ``ahmpc.tools.vf_minimum``: the minimiser of a known quadratic, and the edit
that zeroes linear terms (issue 11, N = 5's value function)."""

import numpy as np
import pytest

from ahmpc.tools.vf_minimum import minimiser, with_zero_linear
from ahmpc.value_function import QuadraticValueFunction


def test_minimiser_of_a_known_quadratic():
    # V = 2 (z0 - 1)^2 + 0.5 (z1 + 3)^2 + 7: P = diag(2, 0.5), q = (-4, 3)
    vf = QuadraticValueFunction(P=np.diag([2.0, 0.5]), q=np.array([-4.0, 3.0]), c=13.5)
    z = minimiser(vf)
    assert z == pytest.approx([1.0, -3.0])
    assert vf(z) == pytest.approx(7.0)
    for dz in ([0.1, 0], [0, -0.1], [-0.05, 0.2]):  # every neighbour costs more
        assert vf(z + np.array(dz)) > vf(z)


def test_minimiser_gives_zero_along_a_flat_direction():
    vf = QuadraticValueFunction(P=np.diag([1.0, 0.0]), q=np.array([-2.0, 0.0]), c=0.0)
    assert minimiser(vf) == pytest.approx([1.0, 0.0])
    # curvature 1e-13 of the largest counts as flat, however large its linear term
    vf = QuadraticValueFunction(P=np.diag([1.0, 1e-13]), q=np.array([-2.0, 0.3]), c=0.0)
    assert minimiser(vf) == pytest.approx([1.0, 0.0])


def test_zeroing_linear_terms_moves_a_diagonal_minimum_to_the_origin_in_those_features_only():
    vf = QuadraticValueFunction(P=np.diag([2.0, 0.5, 4.0]), q=np.array([-4.0, 3.0, 8.0]), c=1.0)
    out = with_zero_linear(vf, [0, 1])
    assert minimiser(out) == pytest.approx([0.0, 0.0, -1.0])
    assert np.array_equal(out.P, vf.P) and out.c == vf.c
    assert vf.q[0] == -4.0  # the input is not modified


def test_zeroing_an_index_outside_the_features_is_a_clear_error():
    vf = QuadraticValueFunction.zero(3)
    with pytest.raises(ValueError, match=r"--zero: feature indices \[3\] outside 0..2"):
        with_zero_linear(vf, [0, 3])
