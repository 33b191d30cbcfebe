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
(vehicle.sqp).

Where a C compiler is at hand, every such function runs as CasADi-generated C instead of in the
virtual machine (:func:`native`), built once per function and machine into a cache: the C does
the same operations in the same order (no fused multiply-add: ``-ffp-contract=off``), so the
bits are the same again (tests/test_symbolic.py), and a call costs a fraction (the outer
sensitivity 6 us against 50 us). Without a compiler, or with ``UUVF_COMPILE=0``, the virtual
machine runs them, with the same results. Nothing here imports zenoh or rerun.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

log = logging.getLogger(__name__)

#: "0" runs every function in CasADi's virtual machine (no compiler is looked for).
COMPILE_ENV = "UUVF_COMPILE"
#: The folder of the compiled functions (default: $XDG_CACHE_HOME/uuvsim, else ~/.cache/uuvsim).
CACHE_ENV = "UUVF_CACHE"
#: How the generated C is compiled. -ffp-contract=off: a * b + c stays two roundings, as in the
#: virtual machine (gcc fuses them at -O2 on machines with FMA, and tests/test_symbolic.py then
#: fails); -O1: the outer sensitivity (400 kB of C) compiles in 3.0 s and a call takes 6.2 us,
#: against 9.5 s and 4.7 us with -O2 (and 46 us in the virtual machine).
COMPILER_FLAGS = ("-O1", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math")
#: CasADi's code generator's options for that C (part of the cache's key).
CODEGEN_OPTIONS = {"with_header": False}
#: Compiled functions loaded in this process, by their cache key's digest.
_loaded: dict[str, ca.Function] = {}
#: What :func:`native` gave for each function object it was given (kept: the id stays theirs).
_by_function: dict[int, tuple[ca.Function, ca.Function]] = {}
#: Functions (by name) whose failed compilation was logged: said once per name and process.
_said: set[str] = set()


def cache_dir() -> Path:
    """Where compiled functions are kept (:data:`CACHE_ENV`)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "uuvsim"


def compiler() -> str | None:
    """The C compiler to build with ($CC, else cc or gcc on the PATH), or None."""
    if os.environ.get(COMPILE_ENV, "1") == "0":
        return None
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


def native(fn: ca.Function) -> ca.Function:
    """``fn`` as compiled C (from the cache, or compiled into it now), or ``fn`` itself where
    there is no compiler (:func:`compiler`) or it failed (said once, as a warning). The key of
    the cache is a digest of the function's serialisation, CasADi's version, the code
    generator's options, the machine's architecture, the compiler and its flags; processes
    that need the same function at once build it once (a lock per function)."""
    cc = compiler()
    if cc is None:
        return fn
    same = _by_function.get(id(fn))
    if same is not None and same[0] is fn:     # a function built once per process
        return same[1]
    out = _native(fn, cc)
    _by_function[id(fn)] = (fn, out)
    return out


def _native(fn: ca.Function, cc: str) -> ca.Function:
    # The key holds the function's serialisation, not its C: with CasADi's version and the
    # generator's options it fixes the C, and it takes a third of the time to make (sim2's six
    # controllers: 0.11 s against 0.36 s), which every controller's start would pay; the C is
    # generated only to compile it.
    key = (fn.serialize(), ca.__version__, repr(CODEGEN_OPTIONS), platform.machine(), cc,
           *COMPILER_FLAGS)
    digest = hashlib.sha256("\0".join(key).encode()).hexdigest()[:24]
    loaded = _loaded.get(digest)
    if loaded is not None:
        return loaded
    folder = cache_dir()
    library = folder / f"{fn.name()}-{digest}.so"
    try:
        if not library.exists():
            folder.mkdir(parents=True, exist_ok=True, mode=0o700)
            with _locked(library.with_suffix(".lock")):
                if not library.exists():
                    _compile(cc, _source(fn), library)
        loaded = ca.external(fn.name(), str(library))
    except (OSError, RuntimeError, subprocess.SubprocessError) as err:
        detail = getattr(err, "stderr", None) or err
        if fn.name() not in _said:
            _said.add(fn.name())
            log.warning("%s: not compiled (%s); CasADi's virtual machine runs it, with the "
                        "same results, more slowly", fn.name(), str(detail).strip()[-400:])
        return fn
    _loaded[digest] = loaded
    return loaded


def _source(fn: ca.Function) -> str:
    """The C of ``fn`` (CasADi's code generator, with CODEGEN_OPTIONS)."""
    gen = ca.CodeGenerator(f"{fn.name()}.c", CODEGEN_OPTIONS)
    gen.add(fn)
    return gen.dump()


def _compile(cc: str, source: str, library: Path) -> None:
    """Compiles ``source`` into ``library``, which appears whole or not at all."""
    with tempfile.TemporaryDirectory(dir=library.parent) as tmp:
        c_file, out = Path(tmp) / f"{library.stem}.c", Path(tmp) / library.name
        c_file.write_text(source, encoding="utf-8")
        subprocess.run([cc, *COMPILER_FLAGS, str(c_file), "-o", str(out), "-lm"],
                       check=True, capture_output=True, text=True, timeout=600)
        out.replace(library)


@contextlib.contextmanager
def _locked(path: Path):
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


class Buffered:
    """A casadi Function called through ``Function.buffer()`` on preallocated arrays: the
    nonzeros of every input and output, read and written in place (no conversions). A call
    sets the first inputs it is given; the others keep what they hold (:meth:`hold`). The
    outputs are the same arrays on every call: copy what is kept."""

    def __init__(self, fn: ca.Function, compiled: bool = True):
        """``compiled``: run it as compiled C where a compiler is at hand (:func:`native`)."""
        #: The function given, and the one that runs (it, or its compiled C).
        self.source = fn
        self.fn = native(fn) if compiled else fn
        fn = self.fn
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
