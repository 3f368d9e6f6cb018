"""Plant FMU hardening (issue 12): exported symbols, two FMUs in one process, checked step sizes and
states, the FMI 2 state table, leaks and forbidden calls. Each test failed before its fix."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmu_plant.build import platform_folder, shared_library_suffix

ROOT = Path(__file__).resolve().parents[1]


def _library(fmu: Path, fmi: str) -> str:
    return f"binaries/{platform_folder(fmi)}/TentaclePlant{shared_library_suffix()}"


# -- 1. only the FMI entry points are exported -----------------------------------------------------

@pytest.mark.skipif(shutil.which("nm") is None, reason="needs binutils' nm")
@pytest.mark.parametrize("fmi", ["2", "3"])
def test_binary_exports_only_fmi_functions(plant_fmu, tmp_path, fmi):
    path = plant_fmu("lightweight", fmi)
    with zipfile.ZipFile(path) as z:
        z.extract(_library(path, fmi), tmp_path)
    out = subprocess.run(["nm", "-D", "--defined-only", str(tmp_path / _library(path, fmi))],
                         capture_output=True, text=True, check=True).stdout
    names = [line.split()[-1] for line in out.splitlines() if line.strip()]
    assert len(names) > 40, names  # the FMI API itself is there
    assert [n for n in names if not n.startswith(f"fmi{fmi}")] == []


# -- 4. two different plant FMUs in one process (RTLD_GLOBAL) --------------------------------------

_TRAJECTORY_SCRIPT = r"""
import ctypes, json, sys, zipfile
from fmpy import simulate_fmu
fmi, lib, out_dir = sys.argv[1], sys.argv[2], sys.argv[3]
fmus = sys.argv[4:]
dirs, handles = [], []
for k, fmu in enumerate(fmus):
    d = f"{out_dir}/u{k}"
    zipfile.ZipFile(fmu).extractall(d)
    handles.append(ctypes.CDLL(f"{d}/{lib}", mode=ctypes.RTLD_GLOBAL))  # as some importers do
    dirs.append(d)
result = []
for d in dirs:
    r = simulate_fmu(d, fmi_type="CoSimulation", stop_time=0.2, output_interval=1e-2,
                     output=["arm1.q[1]", "arm2.q[2]", "object.x", "object.z"])
    result.append([list(map(float, r[n])) for n in r.dtype.names])
print(json.dumps(result))
"""


def _trajectories(fmi: str, fmus: list[Path], tmp_path: Path) -> list[np.ndarray]:
    out_dir = tmp_path / f"run{len(list(tmp_path.iterdir()))}"
    out_dir.mkdir()
    proc = subprocess.run([sys.executable, "-c", _TRAJECTORY_SCRIPT, fmi, _library(fmus[0], fmi), str(out_dir),
                           *map(str, fmus)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return [np.array(t) for t in json.loads(proc.stdout.splitlines()[-1])]


@pytest.mark.slow
@pytest.mark.parametrize("fmi", ["2", "3"])
def test_two_different_plant_fmus_in_one_process(plant_fmu, tmp_path, fmi):
    """2x7 lightweight and 2x3 distributed, loaded RTLD_GLOBAL in both orders: each gives its own trajectory."""
    light = plant_fmu("lightweight", fmi, 2, 7)
    dist = plant_fmu("distributed", fmi, 2, 3)
    alone_light, = _trajectories(fmi, [light], tmp_path)
    alone_dist, = _trajectories(fmi, [dist], tmp_path)
    assert np.abs(alone_light - alone_dist).max() > 1e-6  # the two models really differ
    first_light = _trajectories(fmi, [light, dist], tmp_path)
    first_dist = _trajectories(fmi, [dist, light], tmp_path)
    np.testing.assert_array_equal(first_light[0], alone_light)
    np.testing.assert_array_equal(first_light[1], alone_dist)
    np.testing.assert_array_equal(first_dist[0], alone_dist)
    np.testing.assert_array_equal(first_dist[1], alone_light)
