"""The DRMPC controller of one follower UUV (paper section 3)."""

import uuvsim  # noqa: F401  (first: one thread per process, see uuvsim.threads)
