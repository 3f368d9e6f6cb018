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
