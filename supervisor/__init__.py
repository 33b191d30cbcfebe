"""Launching, faults, the recording and the summary of a run."""

import uuvsim  # noqa: F401  (first: one thread per process, see uuvsim.threads)
