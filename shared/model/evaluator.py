"""Fast numeric evaluation of a CasADi function with preallocated buffers (no DM conversions).

A ``casadi.Function`` called from Python converts every argument to a DM and back: ~20 us per call. The
buffer interface evaluates the same function on numpy arrays in place, which is what the simulator,
the observer and the identification need at 100-1000 Hz.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


class Evaluator:
    """Evaluate ``fn`` on float64 numpy arrays: ``out = ev(a, b, ...)`` (outputs are reused buffers).

    The returned arrays are owned by the evaluator and overwritten by the next call: copy what you keep.
    """

    def __init__(self, fn: ca.Function) -> None:
        self.fn = fn
        self._args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self._res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._buf, self._trigger = fn.buffer()
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]  # the form casadi documents
        for i, r in enumerate(self._res):
            self._buf.set_res(i, memoryview(r))  # type: ignore[call-arg, arg-type]

    def __call__(self, *args: np.ndarray | float) -> tuple[np.ndarray, ...]:
        if len(args) != len(self._args):
            raise TypeError(f"{self.fn.name()} takes {len(self._args)} arguments, got {len(args)}")
        for dst, src in zip(self._args, args, strict=True):
            dst[:] = src
        self._trigger()
        return tuple(self._res)
