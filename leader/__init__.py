"""The virtual leader UUV_0 and its reference path."""

import uuvsim  # noqa: F401  (first: one thread per process, see uuvsim.threads)
