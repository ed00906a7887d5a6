"""One BLAS thread per process: what the stack's processes run with.

NumPy's and SciPy's OpenBLAS start a worker thread per core and hand a product to them once it is large enough
(the NMPC's condensing, the observer's covariances). After each call those workers *spin* for a while waiting
for the next one. A service does a few such calls per control period and then waits for its next sample, so
its workers spin through the wait, in every service of a real-time stack on the roller's two cores; under
``SCHED_FIFO`` a spinning worker at the control path's priority holds a core away from control itself, long
enough for the command gate's silence limit. The matrices are too small for a second thread to pay in a
process that waits between them: one thread does the same work in a fraction of the CPU.

:func:`one_blas_thread` limits the libraries already loaded (threadpoolctl) and sets the libraries' own
variables, so that one loaded later and every child process (the launcher's services and viewers) starts with
one thread. A variable the user set is kept: that is the way to ask for more. The services and ``uarr up`` call
it; the in-process tools (the experiment, the identification) do not: a process that is busy without waits
gains from a second thread where the other core is free.
"""

from __future__ import annotations

import os

from threadpoolctl import threadpool_limits

THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_blas_thread() -> int:
    """Limit this process's BLAS to ``OPENBLAS_NUM_THREADS`` (1 unless the user set it to a positive count:
    anything else counts as unset); returns the limit."""
    for var in THREAD_VARS:
        os.environ.setdefault(var, "1")
    asked = os.environ["OPENBLAS_NUM_THREADS"].strip()
    n = int(asked) if asked.isdigit() and int(asked) > 0 else 1
    threadpool_limits(limits=n, user_api="blas")
    return n
