"""ahmpc.systems.numeric: buffered evaluation agrees bit for bit with CasADi's DM call."""

import copy
import pickle

import casadi as ca
import numpy as np
import pytest

from ahmpc.config import load_config
from ahmpc.systems import make_model
from ahmpc.systems.numeric import NumericFunction


def _dm_call(f: ca.Function, *args) -> list[np.ndarray]:
    out = f.call([ca.DM(np.asarray(a, dtype=float)) for a in args])
    return [np.asarray(o).ravel(order="F") for o in out]


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_plant_functions_bitwise_equal_to_dm_call(system):
    model = make_model(load_config(), system)
    rng = np.random.default_rng(3)
    functions = {"F": (model.discrete(4), (model.nx, model.nu)),
                 "stage_cost": (model.stage_cost, (model.nx, model.nu, model.np_stage)),
                 "z": (model.z, (model.nx, model.np_stage))}
    for name, (f, sizes) in functions.items():
        fast = NumericFunction(f)
        for _ in range(20):
            args = [rng.normal(size=n) * 3 for n in sizes]
            got, want = fast(*args), _dm_call(f, *args)
            assert len(got) == len(want)
            for g, w in zip(got, want):
                assert g.dtype == np.float64 and g.shape == w.shape
                assert np.array_equal(g, w), name


def test_outputs_are_copies_and_copies_work():
    x = ca.SX.sym("x", 2)
    f = NumericFunction(ca.Function("f", [x], [2 * x, ca.sumsqr(x)]))
    a, b = f(np.array([1.0, 2.0]))
    a2, _ = f(np.array([3.0, 4.0]))
    assert np.array_equal(a, [2.0, 4.0]) and np.array_equal(b, [5.0]) and np.array_equal(a2, [6.0, 8.0])
    for clone in (copy.deepcopy(f), pickle.loads(pickle.dumps(f))):
        assert np.array_equal(clone(np.array([1.0, -1.0]))[0], [2.0, -2.0])


def test_wrong_arguments_refused():
    x = ca.SX.sym("x", 2)
    f = NumericFunction(ca.Function("f", [x], [x]))
    with pytest.raises(ValueError, match="argument 0 has 3 entries"):
        f(np.zeros(3))
    with pytest.raises(TypeError, match="takes 1 arguments"):
        f(np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="sparse"):
        NumericFunction(ca.Function("g", [x], [ca.SX(ca.Sparsity.diag(2))]))
