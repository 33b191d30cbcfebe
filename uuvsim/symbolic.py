"""CasADi functions of the model's scalar formulas, called from Python at little cost (pure core).

The plant's RK4 step and the observer's sub-steps are a few thousand scalar operations on Python
floats; CasADi's virtual machine does the same operations, in the same order, in C++, and IEEE
arithmetic gives the same bits (cos, sin and pow are the C library's, as for Python's floats).
So :mod:`uuvsim.model` writes each formula once, over ``xp = math`` for floats or ``xp = casadi``
for symbols, and the symbols are built into a Function once per process, the vehicle's
parameters among its inputs (:func:`params_symbols`). Where CasADi would simplify an expression
differently from Python (``x + 0.0`` dropped, ``u**3`` expanded to ``u * sq(u)``, ``(1 / m) y``
turned into ``y / m``), the value is an input instead (tests/test_model.py and
tests/test_feso.py hold them bit for bit). The outer solver's functions are called the same way
(vehicle.sqp). Nothing here imports zenoh or rerun.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


class Buffered:
    """A casadi Function called through ``Function.buffer()`` on preallocated arrays: the
    nonzeros of every input and output, read and written in place (no conversions). A call
    sets the first inputs it is given; the others keep what they hold (:meth:`hold`). The
    outputs are the same arrays on every call: copy what is kept."""

    def __init__(self, fn: ca.Function):
        self._buf, self._call = fn.buffer()
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a).cast("B"))
        for i, a in enumerate(self.res):
            self._buf.set_res(i, memoryview(a).cast("B"))

    def hold(self, index: int, value) -> None:
        """Sets input ``index`` for every later call (one not given in the calls)."""
        self.args[index][:] = value

    def __call__(self, *args) -> list[np.ndarray]:
        if len(args) > len(self.args):
            raise TypeError(f"{len(args)} inputs given, the function has {len(self.args)}")
        for dst, src in zip(self.args, args, strict=False):   # the rest held
            dst[:] = src
        self._call()
        return self.res


def params_symbols(params_type):
    """(the 15 inputs, a ``params_type`` of their elements): the vehicle's parameters as
    symbols, so that one function built per process serves every vehicle (the same operations
    on the same values as on floats; :func:`params_values` gives the input)."""
    sym = ca.SX.sym("params", 15)
    mass, lin, quad = (tuple(sym[k] for k in range(j, j + 5)) for j in (0, 5, 10))
    return sym, params_type(mass=mass, linear_damping=lin, quadratic_damping=quad)


def params_values(params) -> list[float]:
    """The input :func:`params_symbols` stands for: mass, linear and quadratic damping."""
    return [*params.mass, *params.linear_damping, *params.quadratic_damping]
