"""A compiled block function whose cached library is corrupt is rebuilt, not loaded (no Bus error)."""

from __future__ import annotations

import os
import subprocess
import sys

SCRIPT = """
import casadi as ca, numpy as np
from controllers.compiled import compile_function
x = ca.SX.sym('x', 2)
print(compile_function(ca.Function('sq_cache_test', [x], [x * x]))(np.array([2.0, 3.0]))[0].ravel().tolist())
"""


def test_truncated_library_is_reported_and_rebuilt(tmp_path):
    env = {**os.environ, "TENTACLE_COSIM_CACHE": str(tmp_path)}
    first = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=120)
    assert first.returncode == 0 and first.stdout.strip() == "[4.0, 9.0]", first.stderr
    (lib,) = (tmp_path / "functions").glob("sq_cache_test-*.so")
    lib.write_bytes(lib.read_bytes()[:100])
    again = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=120)
    assert again.returncode == 0 and again.stdout.strip() == "[4.0, 9.0]", again.stderr
    assert "is corrupt (100 bytes" in again.stderr and "rebuilding it" in again.stderr


def _function(scale: float, name: str = "scaled_key_test"):
    import casadi as ca

    x = ca.SX.sym("x", 3)
    return ca.Function(name, [x], [scale * ca.sin(x) + x[0]])


def test_the_library_key_follows_the_function_exactly():
    import numpy as np

    from controllers.compiled import function_key

    key = function_key(_function(2.0))
    assert function_key(_function(2.0)) == key  # rebuilt identically: the same entry
    assert function_key(_function(float(np.nextafter(2.0, 3.0)))) != key  # one ulp in a constant
    assert function_key(_function(2.0, "renamed_key_test")) != key


def test_a_cache_hit_generates_no_code_and_a_changed_function_is_compiled(tmp_path, monkeypatch):
    import casadi as ca
    import numpy as np

    import controllers.compiled as compiled

    monkeypatch.setenv("TENTACLE_COSIM_CACHE", str(tmp_path))
    first = compiled.compile_function(_function(2.0))
    assert np.allclose(first(np.array([0.5, 1.0, 2.0]))[0].ravel(), 2.0 * np.sin([0.5, 1.0, 2.0]) + 0.5)
    generated = []
    real = ca.CodeGenerator

    def spy(*args, **kwargs):
        generated.append(args[0])
        return real(*args, **kwargs)

    monkeypatch.setattr(compiled.ca, "CodeGenerator", spy)
    again = compiled.compile_function(_function(2.0))
    assert generated == [] and np.array_equal(again(np.array([0.5, 1.0, 2.0]))[0], first._outputs[0])
    other = compiled.compile_function(_function(3.0))
    assert generated == ["scaled_key_test.c"] and len(list((tmp_path / "functions").glob("scaled_key_test-*.so"))) == 2
    assert np.allclose(other(np.array([0.5, 1.0, 2.0]))[0].ravel(), 3.0 * np.sin([0.5, 1.0, 2.0]) + 0.5)
