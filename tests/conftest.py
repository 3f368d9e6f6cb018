"""Shared fixtures: plant FMUs are built once per test session (through the build cache).

The suite never uses the user's build cache: :func:`pytest_configure` points
``TENTACLE_COSIM_CACHE`` (read by every build, and inherited by the CLI run in
subprocesses) at a cache of its own in pytest's cache directory
(``.pytest_cache/d/build-cache``), kept between sessions so that a second
session does not rebuild; and ``MPLCONFIGDIR`` at a temporary directory.
"""

from __future__ import annotations

import os
import tempfile

import pytest

from fmu_plant.build import build_fmu
from fmu_plant.model import ModelSpec, PlantModel


def pytest_configure(config: pytest.Config) -> None:
    cache = getattr(config, "cache", None)  # None with -p no:cacheprovider
    path = cache.mkdir("build-cache") if cache is not None else tempfile.mkdtemp(prefix="tentacle-test-cache-")
    os.environ["TENTACLE_COSIM_CACHE"] = str(path)
    # Matplotlib's configuration and font cache (in this process, the figure workers and the CLI subprocesses)
    # go to a temporary directory, not the user's ~/.config and ~/.cache.
    os.environ.setdefault("MPLCONFIGDIR", tempfile.mkdtemp(prefix="tentacle-test-mpl-"))


@pytest.fixture(scope="session")
def plant_fmu():
    """``plant_fmu(arm_model="lightweight", fmi="2", n_arms=2, n_segments=7)`` -> Path of a built FMU."""
    built = {}

    def get(arm_model: str = "lightweight", fmi: str = "2", n_arms: int = 2, n_segments: int = 7):
        key = (arm_model, fmi, n_arms, n_segments)
        if key not in built:
            built[key] = build_fmu(ModelSpec(n_arms, n_segments, arm_model), fmi).path
        return built[key]

    return get


@pytest.fixture(scope="session")
def plant_model():
    """``plant_model(arm_model)`` -> the CasADi PlantModel behind the FMU."""
    models = {}

    def get(arm_model: str = "lightweight", n_arms: int = 2, n_segments: int = 7):
        key = (arm_model, n_arms, n_segments)
        if key not in models:
            models[key] = PlantModel(ModelSpec(n_arms, n_segments, arm_model))
        return models[key]

    return get
