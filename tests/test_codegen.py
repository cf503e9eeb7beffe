"""The compile cache: a compile is announced once, and a cached library loads silently.

The cache's behaviour on full, read-only or missing folders is in tests/test_faults.py.
"""

from __future__ import annotations

import logging

import casadi as ca
import pytest

from lavctl.codegen import _find_compiler, compile_function


def test_a_compile_is_announced_only_when_no_cached_library_exists(tmp_path, monkeypatch, caplog):
    if _find_compiler() is None:
        pytest.skip("no C compiler: nothing is compiled, nothing announced")
    monkeypatch.setenv("LAVCTL_CACHE", str(tmp_path / "cache"))
    x = ca.SX.sym("x")
    fun = ca.Function("lavctl_closed_loop_test", [x], [2 * x])
    with caplog.at_level(logging.INFO, logger="lavctl.compile"):
        compile_function(fun)
        first = [r.getMessage() for r in caplog.records]
        caplog.clear()
        compiled, backend = compile_function(fun)  # now cached: silent
    assert first == ["compiling the closed loop (once, about 1 s)..."]
    assert caplog.records == [] and backend == "compiled" and float(compiled(3.0)) == 6.0
