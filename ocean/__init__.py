"""The true plants of every UUV and the simulation clock."""

import uuvsim  # noqa: F401  (first: one thread per process, see uuvsim.threads)
