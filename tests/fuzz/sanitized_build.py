"""pytest plugin (``-p sanitized_build``): every plant FMU the tests build is compiled with the sanitizers.

Loaded before the conftest files import ``build_fmu``, so the plant_fmu fixture and the tests that call
``build_fmu`` themselves all get binaries built with ``sanitize.SANITIZE_FLAGS`` (a separate cache entry).
The Python process must run with libasan preloaded; tests/test_fmu_fuzz.py does that.
"""

from __future__ import annotations

import functools

from sanitize import SANITIZE_FLAGS

import fmu_plant.build as _build

_build.build_fmu = functools.partial(_build.build_fmu, extra_flags=SANITIZE_FLAGS)
