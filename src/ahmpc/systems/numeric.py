"""CasADi functions evaluated on numbers without conversion: ``Function.buffer()`` on numpy arrays.

Calling a CasADi ``Function`` from Python with numpy arrays converts every argument to a ``DM``
and every result back (tens of microseconds per argument). The plant calls a handful of
them every closed-loop step (its integrator, the stage cost, the value-function input), which
added up to about a millisecond per step on the unicycle. ``Function.buffer()`` evaluates the
same function on caller-owned contiguous arrays: the same code on the same numbers, so the
results agree bit for bit with the ``DM`` call (``tests/test_numeric.py``).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np


def bound_buffer(function: ca.Function) -> tuple[Any, Any, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """``(buffer, evaluate, inputs, outputs)``: ``function``'s buffer with one numpy array per input
    and output (by name, ``nnz`` entries each) bound to it; ``evaluate()`` computes the outputs
    from the inputs in place."""
    buffer, evaluate = function.buffer()
    inputs = {function.name_in(i): np.zeros(function.nnz_in(i)) for i in range(function.n_in())}
    outputs = {function.name_out(i): np.zeros(function.nnz_out(i)) for i in range(function.n_out())}
    for i, a in enumerate(inputs.values()):
        buffer.set_arg(i, memoryview(a))
    for i, a in enumerate(outputs.values()):
        buffer.set_res(i, memoryview(a))
    return buffer, evaluate, inputs, outputs


class NumericFunction:
    """``function(*args)`` on numbers: each output as a flat float array (a copy).

    Args:
        function: a CasADi function with dense inputs and outputs (vectors: a numpy argument
            is taken flat, in CasADi's column-major order for a matrix).
    """

    def __init__(self, function: ca.Function):
        for kind, n, sparsity in (("input", function.n_in(), function.sparsity_in),
                                  ("output", function.n_out(), function.sparsity_out)):
            for i in range(n):
                if not sparsity(i).is_dense():
                    raise ValueError(f"{function.name()}: {kind} {i} is sparse; NumericFunction takes dense ones only")
        self.function = function
        self._buffer, self._evaluate, inputs, outputs = bound_buffer(function)
        self._in, self._out = list(inputs.values()), list(outputs.values())

    def __reduce__(self):
        """Copies and pickles rebuild the buffer around the function."""
        return NumericFunction, (self.function,)

    def __call__(self, *args: Any) -> list[np.ndarray]:
        if len(args) != len(self._in):
            raise TypeError(f"{self.function.name()} takes {len(self._in)} arguments, got {len(args)}")
        for i, (target, value) in enumerate(zip(self._in, args)):
            value = np.asarray(value, dtype=float).ravel(order="F")
            if value.shape != target.shape:
                raise ValueError(f"{self.function.name()}: argument {i} has {value.size} entries, "
                                 f"the function needs {target.size}")
            target[:] = value
        self._evaluate()
        return [out.copy() for out in self._out]
