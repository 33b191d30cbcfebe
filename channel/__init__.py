"""The acoustic channel between the UUVs."""

import uuvsim  # noqa: F401  (first: one thread per process, see uuvsim.threads)
