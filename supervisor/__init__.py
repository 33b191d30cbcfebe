"""The supervisor, by job (docs/architecture.md, "Layout"): ``run`` (the command line and the
live processes), ``results`` (what a run leaves), ``reference`` (the in-process runner) and
``studies`` (report, sweep, reproduce, bench, margin). ``python -m supervisor`` is the command
line."""

import uuvsim  # noqa: F401  (first: one thread per process, see uuvsim.threads)
