"""The model's and the solver's CasADi functions as compiled C (uuvsim.symbolic.native): the same
bits as CasADi's virtual machine, built once into the cache, and the virtual machine where there
is no compiler or it fails."""

import logging

import casadi as ca
import numpy as np
import pytest

from supervisor.reference import inprocess
from uuvsim import symbolic
from uuvsim.scenario import load, with_overrides
from vehicle.feso import substeps_function

needs_compiler = pytest.mark.skipif(symbolic.compiler() is None,
                                    reason="no C compiler (the virtual machine runs everything)")


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    """An empty cache, and no function of this process's earlier compilations remembered."""
    monkeypatch.setenv(symbolic.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(symbolic, "_loaded", {})
    monkeypatch.setattr(symbolic, "_by_function", {})
    monkeypatch.setattr(symbolic, "_said", set())
    return tmp_path / "cache"


def _inputs_of_a_run(monkeypatch) -> list[tuple[ca.Function, list[list[np.ndarray]]]]:
    """Every function a short sim2 run calls (the plant's RK4 step, the observer's sub-steps and
    each follower's three of the outer solver), each with the inputs of its first calls, run
    interpreted."""
    monkeypatch.setenv(symbolic.COMPILE_ENV, "0")
    seen: dict[int, tuple[ca.Function, list]] = {}
    call = symbolic.Buffered.__call__

    def recording(self, *args):
        out = call(self, *args)
        fn, calls = seen.setdefault(id(self.source), (self.source, []))
        if len(calls) < 200:
            calls.append([a.copy() for a in self.args])
        return out
    monkeypatch.setattr(symbolic.Buffered, "__call__", recording)
    scenario = with_overrides(load("sim2"), duration_s=12.0)
    inprocess.run(scenario)
    monkeypatch.setenv(symbolic.COMPILE_ENV, "1")
    monkeypatch.setattr(symbolic.Buffered, "__call__", call)
    return list(seen.values())


@needs_compiler
def test_compiled_functions_give_the_virtual_machines_bits(monkeypatch):
    seen = _inputs_of_a_run(monkeypatch)
    assert {fn.name() for fn, _ in seen} == {"plant_rk4", "feso_substeps", "outer_sensitivity",
                                             "outer_gn_data", "outer_point"}
    for fn, calls in seen:
        name = fn.name()
        compiled = symbolic.native(fn)
        assert compiled is not fn, f"{name} was not compiled"
        vm, c = symbolic.Buffered(fn, compiled=False), symbolic.Buffered(compiled, compiled=False)
        for args in calls:
            want = [r.copy() for r in vm(*args)]
            got = [r.copy() for r in c(*args)]
            for w, g in zip(want, got, strict=True):
                assert np.isfinite(w).all()
                assert np.array_equal(w.view(np.int64), g.view(np.int64)), name


@needs_compiler
def test_a_function_is_compiled_once_then_loaded_from_the_cache(fresh_cache, monkeypatch):
    fn = substeps_function(0.02, 10)
    first = symbolic.native(fn)
    libraries = sorted(fresh_cache.glob("*.so"))
    assert len(libraries) == 1 and first is not fn
    # a new process (nothing remembered) that may not compile: the cache serves
    monkeypatch.setattr(symbolic, "_loaded", {})
    monkeypatch.setattr(symbolic, "_by_function", {})

    def compile_again(*_):
        raise AssertionError("compiled again")
    with monkeypatch.context() as stubbed:
        stubbed.setattr(symbolic, "_compile", compile_again)
        stubbed.setattr(symbolic, "_source", compile_again)     # nor its C generated
        assert symbolic.native(fn) is not fn
        # the key is the function's content: the same function in another object is the same
        # library
        again = ca.Function.deserialize(fn.serialize())
        assert again is not fn and symbolic.native(again) is not again
        assert sorted(fresh_cache.glob("*.so")) == libraries
    # and another function is another library
    other = substeps_function(0.02, 5)
    assert symbolic.native(other) is not other
    assert len(list(fresh_cache.glob("*.so"))) == 2


def test_without_a_working_compiler_the_virtual_machine_runs_it(fresh_cache, monkeypatch,
                                                                 caplog):
    fn = substeps_function(0.02, 10)
    monkeypatch.setenv("CC", "false")              # exits 1: a compiler that fails
    with caplog.at_level(logging.WARNING, logger=symbolic.__name__):
        assert symbolic.native(fn) is fn
    assert "feso_substeps: not compiled" in caplog.text
    assert not list(fresh_cache.glob("*.so"))
    monkeypatch.setenv(symbolic.COMPILE_ENV, "0")   # asked not to compile: not even tried
    monkeypatch.setattr(symbolic, "_by_function", {})
    assert symbolic.compiler() is None
    assert symbolic.native(fn) is fn
