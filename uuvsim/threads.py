"""One thread per process for the numeric libraries (OpenBLAS, OpenMP, MKL, ...).

Nine processes of a run on a few cores must not each start a thread pool that spins against the
others (on two cores that cost 15 s of system time in a 60 s smoke run), and a run's result must
not depend on the machine: with two OpenBLAS threads the trajectory of smoke differed from the
one-thread run in the last bits, and so did its hash.

The thread counts are read by the libraries when they load, so :func:`pin` must run before numpy
or casadi is imported: ``uuvsim/__init__.py`` calls it, and every package of the project imports
``uuvsim`` on its first line. The values are forced, not defaulted: a user's
``OPENBLAS_NUM_THREADS=8`` would otherwise change the run. Children inherit the environment.

Zenoh's own runtime (Rust, read from ``ZENOH_RUNTIME`` when the first session opens) gets one
worker thread that serves all of its pools, unless the user set it: the pools' idle workers on
ten processes cost system time for nothing (sim2 for 300 s through the processes on two cores:
CPU -4.5 %, wall -4 %, system time -30 %, paired runs). It cannot change a result.
"""

from __future__ import annotations

import os
import sys
import warnings

#: Every variable a numeric library of ours (or of numpy's builds) reads for its thread count.
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
                    "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")

#: Zenoh's runtime configuration (RON): one worker, to which every other pool hands over.
ZENOH_RUNTIME = ("(app: (worker_threads: 1), acc: (handover: app), tx: (handover: app), "
                 "rx: (handover: app), net: (handover: app))")


def pin() -> None:
    """Sets every THREAD_VARIABLES to 1 (and ZENOH_RUNTIME, unless set); warns if numpy was
    loaded before (too late for it)."""
    late = "numpy" in sys.modules and any(os.environ.get(v) != "1" for v in THREAD_VARIABLES)
    for name in THREAD_VARIABLES:
        os.environ[name] = "1"
    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    if late:
        warnings.warn("uuvsim was imported after numpy: numpy's BLAS may run several threads, "
                      "and results may then depend on the machine (import uuvsim first)",
                      RuntimeWarning, stacklevel=3)
