"""Robustness sweeps over uncertain parameters, run on Dask.

``tentacle-cosim sweep`` runs the closed-loop scenario once per point of a
parameter grid (or of a Monte Carlo sample) and tabulates the metrics of each
run. Dask is the engine: by default an embedded local cluster of worker
*processes* on this machine's cores (one thread each: CasADi and fmpy are not
thread-safe enough to share a process), or an existing cluster given by its
scheduler address.

Points
------
``--grid KEY=START:STOP:COUNT``
    ``COUNT`` values from ``START`` to ``STOP`` inclusive (``numpy.linspace``);
    integers when ``START`` and ``STOP`` are integers and every value is one.
``--grid KEY=V1,V2,...``
    The listed values, read as TOML values (numbers, ``true``/``false``,
    strings; a bare word is a string).

Several ``--grid`` options give the Cartesian product (the first key varies
slowest). With ``--samples N [--seed S]`` the sweep is a Monte Carlo sample of
``N`` points instead: every key is drawn independently, a range ``LO:HI`` (no
count) uniformly from ``[LO, HI]``, a list uniformly among its values.

A key is a scenario key (``section.key``: ``simulation.stop``,
``controller.gains.v2``, ``force_distribution.mu``, ``plant.parameters.NAME``)
or the name of an FMU parameter of the plant (``object.m``, ``arm1.c[3]``),
which stands for ``plant.parameters.NAME``. Every point is validated before
anything runs or is written: its scenario is built by
:func:`cosim.scenario.load`, FMU parameter names and their ranges are checked
against the plant's model description, and the configurations of the blocks
are built. An error names the ``--grid`` key.

Execution
---------
The plant FMU is built (or taken from the build cache) once, in the client;
its bytes are submitted once to the cluster as a task of their own, so a worker
fetches them once and a lost copy is recomputed from the scheduler's record.
Each worker writes them to one temporary file per content hash and points
``plant.fmu`` at it: workers never build an FMU, and the tunable parameters
change per run without a rebuild. The controller blocks' generated C is taken
from the build cache (``$TENTACLE_COSIM_CACHE`` ...); the client assembles the
first point once before the workers start, so a local cluster finds the cache
warm. Each run executes the scenario's ``controller.type`` only
(``controller.compare_conventional`` is ignored: sweep ``controller.type`` to
compare).

The local cluster's worker processes are forked from a server process that
has imported the toolchain (:mod:`cosim.worker_server`; ``tentacle-cosim
sweep`` starts it before planning, so its imports overlap the plan), not
spawned as new interpreters that each import it again; where the platform
has no fork server, they are spawned.

A run ends as ``ok`` (completed), ``diverged`` (started and stopped early: the
divergence check of ``tentacle-cosim run`` or a plant error during the run) or
``failed`` (could not be built or started, or its worker was lost more often
than the scheduler allows). A point's own error is returned as data and never
stops the others; environmental errors of a worker (``OSError``,
``MemoryError``) are raised so that Dask retries the run (``--retries``) before
it is recorded as failed. A worker that dies mid-run loses its run; the
scheduler reschedules it on the other workers.

Outputs (``--out DIR``)
-----------------------
``sweep.csv``
    One row per point: ``run`` (index in the sweep), ``point`` (content hash of
    the scenario and the point's values), the parameters (named as given), the
    metrics of ``summary.json``, ``status``, ``error`` and ``worker``
    (host:pid). Same conventions as ``results.csv``: quoted names, strings
    quoted, ``.`` decimal separator, SI units, an empty field for a missing
    value. Rewritten atomically after every finished run.
``sweep.units.json``
    The unit of every column (``null``: unknown or not a quantity).
``sweep.json``
    The sweep definition, the scenario hash, the plant FMU(s), the counts.
``scenario.toml``
    The base scenario (with ``--set``) as run.
``sweep.png``
    Each metric against the first parameter (1 mm line on the error panels).
``runs/POINT/`` (``--keep-runs``)
    ``results.csv``, ``summary.json``, ``scenario.toml`` of every run, as
    written by ``tentacle-cosim run`` (figures off).

Re-running with the same ``--out`` skips the points already finished (``ok`` or
``diverged``, matched by scenario hash and parameter values) and runs the rest
(new and ``failed`` points); finished rows of points no longer in the grid are
kept after the others. The scenario hash covers the base scenario with
``--set`` except what a sweep ignores (``controller.compare_conventional``,
``[output]``). A directory holding a sweep of another scenario or over other
keys is refused; a changed plant FMU (a new toolchain) is warned about.

Workers of an existing cluster need tentacle-cosim installed (checked when the
sweep connects) and a C compiler only if their build cache lacks the
controllers' generated C (compiled once per machine, then reused).
"""

from __future__ import annotations

import argparse
import copy
import csv
import hashlib
import io
import itertools
import json
import math
import os
import re
import socket
import sys
import tempfile
import time
import tomllib
import uuid
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from difflib import get_close_matches
from pathlib import Path
from typing import Any

import numpy as np

from cosim.progress import status_logger
from cosim.recorder import write_atomic, write_json
from cosim.scenario import SCHEMA, Scenario, ScenarioError, key_target, load, parse_set

_log = status_logger(__name__)

TABLE, UNITS, DEFINITION, FIGURE, RUNS = "sweep.csv", "sweep.units.json", "sweep.json", "sweep.png", "runs"
STATUSES = ("ok", "diverged", "failed")
FINISHED = ("ok", "diverged")

#: Metric columns of ``sweep.csv`` (the keys of ``summary.json``) and their units.
METRICS: dict[str, str] = {
    "rms_error_cycle1_m": "m",
    "rms_error_cycle2_m": "m",
    "cycle2_over_cycle1": "1",
    "initial_error_m": "m",
    "max_error_m": "m",
    "max_error_cycle1_m": "m",
    "max_error_cycle2_m": "m",
    "final_error_m": "m",
    "max_abs_force_N": "N",
    "max_abs_desired_force_N": "N",
    "max_constraint_drift_m": "m",
    "reach_time_s": "s",
    "gain_switch_time_s": "s",
    "ik_cycle_repeat_rad": "rad",
    "max_relative_angle_rad": "rad",
    "min_self_clearance_m": "m",
    "min_arm_distance_m": "m",
    "simulated_time_s": "s",
    "wall_time_s": "s",
    "real_time_factor": "1",
    "mass_estimate_final_kg": "kg",
}

#: Units of the scenario keys that carry one (FMU parameters take theirs from the FMU).
SCENARIO_UNITS: dict[str, str] = {
    "simulation.step": "s", "simulation.stop": "s", "object.length": "m",
    "trajectory.x0": "m", "trajectory.z0": "m", "trajectory.a": "m", "trajectory.b": "m",
    "trajectory.omega": "rad/s", "trajectory.kp": "1/s",
    "force_distribution.mass": "kg", "force_distribution.mu": "1", "force_distribution.f_max": "N",
    "force_distribution.g": "m/s2", "force_distribution.inertia": "kg.m2",
    "controller.gains.m": "kg.m2", "controller.gains.c": "N.m.s/rad", "controller.gains.delta": "m",
    "controller.gains.G_e": "1/rad", "controller.gains.G_de": "s/rad", "controller.gains.G_c": "1/(N.m)",
    "controller.gains.v1": "N.m.s/rad", "controller.gains.v2": "N.m.s/rad", "controller.gains.p": "1/s",
    "controller.gains.k_conv": "N.m.s/rad", "metrics.reach_radius": "1", "metrics.max_drift": "m",
}

# Structural plant keys: points that differ in them need different FMUs.
_STRUCTURE = ("arm_model", "arms", "segments", "fmi", "fmu")


class SweepError(ValueError):
    """A sweep option (grid, samples, output directory) is not acceptable."""


# -- the points -------------------------------------------------------------------------


@dataclass(frozen=True)
class Axis:
    """One ``--grid`` option.

    Parameters
    ----------
    key : str
        The key as given (the column name in ``sweep.csv``).
    target : tuple of str
        Where the value goes in the scenario: ``(section, key)``, or
        ``("plant", "parameters", NAME)``, ``("controller", "gains", NAME)``.
    values : tuple
        The grid values (a range expanded, or the list).
    bounds : tuple of float or None
        ``(low, high)`` when the option is a range: the sampling interval of
        ``--samples``.
    fmu_parameter : bool
        The key names an FMU parameter (checked against the model description).
    spec : str
        The option text after ``=``.
    count_given : bool
        False for a range ``LO:HI`` without a count (only valid with ``--samples``).
    """

    key: str
    target: tuple[str, ...]
    values: tuple[Any, ...]
    bounds: tuple[float, float] | None
    fmu_parameter: bool
    spec: str
    count_given: bool = True


def _toml_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def _number(key: str, text: str) -> int | float:
    value = _toml_value(text)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise SweepError(f"--grid {key}: expected a finite number in the range, got {text.strip()!r}")
    return value


def target_of(key: str) -> tuple[tuple[str, ...], bool]:
    """Where ``key`` goes in the scenario, and whether it names an FMU parameter.

    Parameters
    ----------
    key : str
        A ``--grid`` key.

    Returns
    -------
    target : tuple of str
        The path of the value in the scenario table.
    fmu_parameter : bool
        True when the value is an FMU parameter (``plant.parameters.NAME``).
    """
    return key_target(key)


def parse_grid(option: str) -> Axis:
    """Parse one ``--grid KEY=START:STOP:COUNT`` or ``--grid KEY=V1,V2,...`` option.

    Parameters
    ----------
    option : str
        The option text.

    Returns
    -------
    Axis

    Raises
    ------
    SweepError
        Naming the key: no ``=``, an empty key, a bad range or count.
    """
    key, sep, spec = option.partition("=")
    key, spec = key.strip(), spec.strip()
    if not sep or not key or not spec:
        raise SweepError(f"--grid: expected KEY=START:STOP:COUNT or KEY=V1,V2,..., got {option!r}")
    target, fmu_parameter = target_of(key)
    if ":" in spec and not spec.startswith(('"', "'")):
        fields_ = spec.split(":")
        if len(fields_) not in (2, 3):
            raise SweepError(f"--grid {key}: expected START:STOP:COUNT (or LO:HI with --samples), got {spec!r}")
        lo, hi = _number(key, fields_[0]), _number(key, fields_[1])
        if hi < lo:
            raise SweepError(f"--grid {key}: expected START <= STOP, got {spec!r}")
        if len(fields_) == 2:
            return Axis(key, target, (), (float(lo), float(hi)), fmu_parameter, spec, count_given=False)
        count = _toml_value(fields_[2])
        if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 100_000:
            raise SweepError(f"--grid {key}: expected a COUNT of 1..100000 values, got {fields_[2]!r}")
        if count == 1 and lo != hi:
            raise SweepError(f"--grid {key}: expected START = STOP with COUNT 1, got {spec!r}")
        # 12 significant digits: 0.85 rather than 0.8500000000000001 (the ends are exact anyway).
        grid = np.array([float(f"{v:.12g}") for v in np.linspace(float(lo), float(hi), count)])
        values: tuple[Any, ...]
        if isinstance(lo, int) and isinstance(hi, int) and np.all(grid == np.round(grid)):
            values = tuple(int(v) for v in np.round(grid))
        else:
            values = tuple(float(v) for v in grid)
        return Axis(key, target, values, (float(lo), float(hi)), fmu_parameter, spec)
    items = [s for s in spec.split(",")]
    if any(not s.strip() for s in items):
        raise SweepError(f"--grid {key}: expected comma-separated values, got {spec!r}")
    values = tuple(_toml_value(s) for s in items)
    schema = SCHEMA.get(target[0], {}).get(target[1]) if len(target) == 2 else None
    if schema is not None and schema[0] is str:  # plant.fmi=2,3: the text of a number, for a string key
        values = tuple(v if isinstance(v, str) else s.strip() for v, s in zip(values, items, strict=True))
    return Axis(key, target, values, None, fmu_parameter, spec)


#: Points a sweep plans at most unless ``--max-points`` says otherwise (each point is validated and
#: held in memory with its scenario before anything runs).
MAX_POINTS = 10_000
#: Seconds ``--scheduler`` waits for the scheduler (and for ``--workers`` workers) by default.
CONNECT_TIMEOUT_S = 10.0


def count_points(axes: Sequence[Axis], samples: int | None = None) -> int:
    """How many points :func:`expand` gives, without expanding them."""
    return samples if samples is not None else math.prod(len(a.values) for a in axes)


def expand(axes: Sequence[Axis], samples: int | None = None, seed: int = 0) -> list[dict[str, Any]]:
    """The points of a sweep: ``{key: value}`` in the order of ``axes`` (see :func:`iter_points`)."""
    return list(iter_points(axes, samples, seed))


def iter_points(axes: Sequence[Axis], samples: int | None = None, seed: int = 0) -> Iterator[dict[str, Any]]:
    """The points of a sweep, one at a time: ``{key: value}`` in the order of ``axes``.

    Parameters
    ----------
    axes : sequence of Axis
        The ``--grid`` options.
    samples : int, optional
        Monte Carlo: draw this many points (ranges uniformly, lists uniformly
        among their values). Without it: the Cartesian product of the grids.
    seed : int
        Seed of the Monte Carlo generator (``numpy.random.default_rng``).

    Returns
    -------
    iterator of dict
        The options are checked when this is called, the points made as they are taken.
    """
    keys = [a.key for a in axes]
    if samples is None:
        for a in axes:
            if not a.count_given:
                raise SweepError(f"--grid {a.key}: expected START:STOP:COUNT (LO:HI is for --samples), "
                                 f"got {a.spec!r}")
        return (dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(a.values for a in axes)))
    for a in axes:
        if a.bounds is not None and a.count_given:
            raise SweepError(f"--grid {a.key}: with --samples a range is the interval LO:HI (no count), "
                             f"got {a.spec!r}")
    return _draw(axes, samples, seed)


def _draw(axes: Sequence[Axis], samples: int, seed: int) -> Iterator[dict[str, Any]]:
    keys = [a.key for a in axes]
    rng = np.random.default_rng(seed)
    columns = []
    for a in axes:
        if a.bounds is not None:
            columns.append([float(v) for v in rng.uniform(a.bounds[0], a.bounds[1], samples)])
        else:
            columns.append([a.values[i] for i in rng.integers(0, len(a.values), samples)])
    return (dict(zip(keys, row, strict=True)) for row in zip(*columns, strict=True))


def _nested(target: Sequence[str], value: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    node = out
    for p in target[:-1]:
        node = node.setdefault(p, {})
    node[target[-1]] = value
    return out


def _deep_merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _lookup(data: Mapping[str, Any], target: Sequence[str]) -> bool:
    node: Any = data
    for p in target:
        if not isinstance(node, Mapping) or p not in node:
            return False
        node = node[p]
    return True


def content_hash(*parts: str) -> str:
    """SHA-256 (first 20 hex digits) of the parts, order-sensitive."""
    h = hashlib.sha256()
    for p in parts:
        data = p.encode()
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest()[:20]


def point_id(scenario_hash: str, values: Mapping[str, Any]) -> str:
    """The identity of a point: its scenario hash and its parameter values."""
    return content_hash(scenario_hash, json.dumps(list(values.items())))


# -- the plan: everything validated before anything runs ---------------------------------


@dataclass(frozen=True)
class Plant:
    """A plant FMU of the sweep, as shipped to the workers."""

    path: Path
    sha256: str
    data: bytes = field(repr=False)
    parameters: dict[str, tuple[float | None, float | None, str | None]] = field(repr=False)


@dataclass(frozen=True)
class Point:
    """One run of the sweep: its values and its full, validated scenario."""

    run: int
    values: dict[str, Any]
    point: str
    scenario: Scenario
    plant: str  # sha256 of its FMU


@dataclass(frozen=True)
class SweepPlan:
    """A validated sweep: the base scenario, the axes, the points and the plant FMU(s)."""

    base: Scenario
    scenario_path: str | None
    sets: tuple[str, ...]
    axes: tuple[Axis, ...]
    samples: int | None
    seed: int | None
    scenario_hash: str
    points: tuple[Point, ...]
    plants: dict[str, Plant]
    units: dict[str, str | None]

    @property
    def keys(self) -> list[str]:
        return [a.key for a in self.axes]

    def definition(self) -> dict[str, Any]:
        return {
            "scenario": self.base.source,
            "scenario_hash": self.scenario_hash,
            "set": list(self.sets),
            "grid": [f"{a.key}={a.spec}" for a in self.axes],
            "keys": self.keys,
            "targets": {a.key: ".".join(a.target) for a in self.axes},
            "mode": "monte-carlo" if self.samples is not None else "grid",
            "samples": self.samples,
            "seed": self.seed,
            "points": len(self.points),
            "plants": {sha: {"fmu": p.path.name, "sha256": sha, "bytes": len(p.data)}
                       for sha, p in self.plants.items()},
            "columns": columns(self.keys),
            "units": self.units,
        }


def _fmu_parameters(path: Path) -> dict[str, tuple[float | None, float | None, str | None]]:
    from fmpy import read_model_description

    md = read_model_description(str(path))
    out = {}
    for v in md.modelVariables:
        if v.causality == "parameter":
            lo = float(v.min) if v.min is not None else None
            hi = float(v.max) if v.max is not None else None
            unit = v.unit or (v.declaredType.unit if v.declaredType else None)
            out[v.name] = (lo, hi, unit)
    return out


def _check_blocks(scn: Scenario) -> None:
    """Build the blocks' configurations as a run does (cheap, no code generation)."""
    from cosim.run import block_configs

    block_configs(scn)


def _scenario_hash(scn: Scenario) -> str:
    """Hash of what a sweep run depends on: the scenario without the keys a sweep ignores."""
    data = copy.deepcopy(scn.data)
    data["controller"].pop("compare_conventional", None)  # a sweep runs controller.type only
    data.pop("output", None)  # figures and animation: not made per run
    return content_hash(Scenario(data, scn.source).to_toml())


def _blame(axes: Sequence[Axis], exc: Exception, values: Mapping[str, Any]) -> SweepError:
    """Name the --grid key(s) an error is about: those the message mentions, else all of them."""
    text = str(exc)
    named = [a for a in axes if a.key in text or ".".join(a.target) in text
             or re.search(rf"(?<![\w.]){re.escape(a.target[-1])}(?![\w])", text)]
    shown = ", ".join(f"{a.key}={values[a.key]!r}" for a in (named or axes))
    return SweepError(f"--grid {shown}: {text}")


def plan_sweep(scenario: str | Path | None, grids: Sequence[str], sets: Sequence[str] = (),
               samples: int | None = None, seed: int | None = None, max_points: int = MAX_POINTS) -> SweepPlan:
    """Validate a sweep completely and build its plant FMU(s); nothing is run or written.

    Parameters
    ----------
    scenario : str or Path or None
        Scenario TOML file (None: the paper scenario).
    grids : sequence of str
        The ``--grid`` options (at least one).
    sets : sequence of str
        The ``--set`` options, applied to every point.
    samples : int, optional
        Monte Carlo sample size (see :func:`expand`).
    seed : int, optional
        Monte Carlo seed (default 0; only with ``samples``).
    max_points : int
        A sweep of more points is refused (counted before any point is made).

    Returns
    -------
    SweepPlan

    Raises
    ------
    SweepError, ScenarioError
        Naming the key: a bad option, an unknown key, a value out of its range.
    """
    if not grids:
        raise SweepError("--grid: expected at least one KEY=SPEC")
    if samples is not None and (isinstance(samples, bool) or not isinstance(samples, int) or samples < 1):
        raise SweepError(f"--samples: expected a positive integer, got {samples!r}")
    if seed is not None and samples is None:
        raise SweepError("--seed: only with --samples")
    axes = tuple(parse_grid(g) for g in grids)
    raw = iter_points(axes, samples, seed or 0)  # checks the options now, makes the points as they are taken
    n_points = count_points(axes, samples)
    if n_points > max_points:
        raise SweepError(f"--grid: the sweep has {n_points} points, more than the limit of {max_points}; "
                         f"pass --max-points {n_points} to plan it anyway (each point is validated and held "
                         "in memory before anything runs)")
    seen: dict[tuple[str, ...], str] = {}
    for a in axes:
        if a.target in seen:
            raise SweepError(f"--grid {a.key}: the same key as --grid {seen[a.target]}")
        seen[a.target] = a.key
    base_over = parse_set(list(sets))
    for a in axes:
        if _lookup(base_over, a.target):
            raise SweepError(f"--grid {a.key}: also given with --set; give it once")
    base = load(scenario, base_over)
    _check_blocks(base)  # errors of the scenario file or of --set, before any grid value is applied
    scenario_hash = _scenario_hash(base)
    if n_points == 0:
        raise SweepError("--grid: the grid has no points")

    points: list[tuple[dict[str, Any], Scenario]] = []
    for values in raw:
        over = copy.deepcopy(base_over)
        for a in axes:
            over = _deep_merge(over, _nested(a.target, values[a.key]))
        try:
            scn = load(scenario, over)
        except ScenarioError as exc:
            raise _blame(axes, exc, values) from exc
        points.append((values, scn))

    # The plant FMU(s): one per distinct structure, built (or taken from the cache) here, once.
    from cosim.run import plant_fmu_path

    by_structure: dict[tuple[Any, ...], str] = {}
    plants: dict[str, Plant] = {}
    point_plant: list[str] = []
    for _, scn in points:
        struct = tuple(scn.data["plant"][k] for k in _STRUCTURE)
        if struct not in by_structure:
            path = plant_fmu_path(scn)
            data = path.read_bytes()
            sha = hashlib.sha256(data).hexdigest()
            by_structure[struct] = sha
            if sha not in plants:
                plants[sha] = Plant(path, sha, data, _fmu_parameters(path))
        point_plant.append(by_structure[struct])

    # Every point: FMU parameter names and ranges, then the blocks' configurations.
    checked_blocks: set[str] = set()
    for (values, scn), sha in zip(points, point_plant, strict=True):
        params = plants[sha].parameters
        for name, value in scn.data["plant"]["parameters"].items():
            grid_key = next((a.key for a in axes if a.target == ("plant", "parameters", name)), None)
            where = f"--grid {grid_key}" if grid_key else f"plant.parameters.{name}"
            if name not in params:
                known = [f"{s}.{k}" for s, ks in SCHEMA.items() for k in ks] + list(params)
                close = get_close_matches(grid_key or name, known, n=3, cutoff=0.6)
                hint = f"; nearest: {', '.join(close)}" if close else ""
                raise SweepError(f"{where}: expected a scenario key (section.key) or an FMU parameter name, "
                                 f"got {grid_key or name!r}{hint}")
            lo, hi, _ = params[name]
            if (lo is not None and value < lo) or (hi is not None and value > hi):
                bounds = f"[{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}]"
                raise SweepError(f"{where}: expected a value in {bounds} (the FMU's range), got {value!r}")
        blocks = {s: scn.data[s] for s in ("object", "trajectory", "force_distribution", "controller", "metrics")}
        blocks["plant"] = {k: v for k, v in scn.data["plant"].items() if k != "parameters"}
        digest = content_hash(json.dumps(blocks, sort_keys=True))
        if digest not in checked_blocks:
            try:
                _check_blocks(scn)
            except ScenarioError as exc:
                raise _blame(axes, exc, values) from exc
            checked_blocks.add(digest)

    units: dict[str, str | None] = {}
    first = plants[point_plant[0]].parameters
    for a in axes:
        if a.fmu_parameter:
            units[a.key] = first.get(a.target[2], (None, None, None))[2]
        else:
            units[a.key] = SCENARIO_UNITS.get(".".join(a.target))
    plan_points = []
    occurrences: dict[str, int] = {}
    for i, ((values, scn), sha) in enumerate(zip(points, point_plant, strict=True)):
        pid = point_id(scenario_hash, values)
        n = occurrences.get(pid, 0)
        occurrences[pid] = n + 1
        if n:  # the same values again (a repeated list value, a Monte Carlo draw of a list): a run of its own
            pid = content_hash(pid, str(n))
        plan_points.append(Point(i, values, pid, scn, sha))
    return SweepPlan(base, str(scenario) if scenario is not None else None, tuple(sets), axes, samples,
                     (seed or 0) if samples is not None else None, scenario_hash, tuple(plan_points), plants,
                     units)


# -- the table ----------------------------------------------------------------------------


def columns(keys: Sequence[str]) -> list[str]:
    """The columns of ``sweep.csv`` for a sweep over ``keys``."""
    return ["run", "point", *keys, *METRICS, "status", "error", "worker"]


def _cell(v: Any) -> Any:
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_table(out: Path, keys: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> None:
    """Write ``sweep.csv`` atomically (rows in ``run`` order)."""
    buf = io.StringIO()
    writer = csv.writer(buf, quoting=csv.QUOTE_NONNUMERIC, lineterminator="\n")
    cols = columns(keys)
    writer.writerow(cols)
    for row in sorted(rows, key=lambda r: r["run"]):
        writer.writerow([_cell(row.get(c)) for c in cols])
    write_atomic(Path(out) / TABLE, buf.getvalue())


def _parse_cell(text: str) -> Any:
    if text == "":
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def read_table(out: Path) -> tuple[list[str], list[dict[str, Any]]]:
    """Read ``sweep.csv`` back: (header, rows); ``([], [])`` when there is none.

    ``point``, ``status``, ``error`` and ``worker`` stay strings, ``run`` is an
    integer, the metrics are floats (None when empty).
    """
    path = Path(out) / TABLE
    if not path.is_file():
        return [], []
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, [])
        rows = []
        for fields_ in reader:
            if len(fields_) != len(header):
                continue  # a torn line cannot happen with atomic writes; skip rather than guess
            row: dict[str, Any] = {}
            for name, text in zip(header, fields_, strict=True):
                if name in ("point", "status", "error", "worker"):
                    row[name] = text
                elif name == "run":
                    row[name] = int(text)
                elif name in METRICS:
                    row[name] = float(text) if text else None
                else:
                    row[name] = _parse_cell(text)
            rows.append(row)
    return header, rows


# -- the worker side ----------------------------------------------------------------------

_LOCAL_FMUS: dict[str, Path] = {}


def _fmu_payload(data: bytes) -> bytes:
    """The plant FMU's bytes, as a task of their own (recomputable if a worker is lost)."""
    return data


def local_fmu(data: bytes, sha256: str, name: str) -> Path:
    """Write the shipped FMU bytes to this machine's temporary directory once per content hash.

    Parameters
    ----------
    data : bytes
        The FMU file.
    sha256 : str
        Its SHA-256 (hex), checked once per process.
    name : str
        The FMU's file name (kept as a suffix, for the logs).

    Returns
    -------
    Path
        The local ``.fmu`` file.
    """
    if sha256 in _LOCAL_FMUS and _LOCAL_FMUS[sha256].is_file():
        return _LOCAL_FMUS[sha256]
    if hashlib.sha256(data).hexdigest() != sha256:
        raise ValueError(f"plant FMU: expected bytes of SHA-256 {sha256[:12]}..., got others")
    path = Path(tempfile.gettempdir()) / "tentacle-cosim-sweep" / f"{sha256[:20]}-{name}"
    if not (path.is_file() and path.stat().st_size == len(data)):
        write_atomic(path, data)  # a temporary file and a rename: safe between workers
    _LOCAL_FMUS[sha256] = path
    return path


def point_task(plan: SweepPlan, p: Point) -> dict[str, Any]:
    """The task of :func:`run_point` for the point ``p`` of ``plan`` (plain data, sent to a worker)."""
    return {"run": p.run, "point": p.point, "values": p.values, "scenario": p.scenario.data,
            "source": p.scenario.source, "fmu_sha256": p.plant, "fmu_name": plan.plants[p.plant].path.name}


#: This process's assembled loop: (key, assembly); see :func:`worker_loop`.
_WORKER_LOOP: list[tuple[str, Any]] = []


def _loop_key(scn: Scenario, path: Path) -> str:
    """Everything an assembled loop depends on except the plant's start values (``plant.parameters``)."""
    data = {**scn.data, "plant": {k: v for k, v in scn.data["plant"].items() if k != "parameters"}}
    return content_hash(str(path), json.dumps(data, sort_keys=True, default=repr))


def worker_loop(scn: Scenario, path: Path) -> Any:
    """The assembled loop (blocks, wiring, plant) of ``scn``, kept from point to point in this process.

    Points of a sweep over plant parameters (``object.m``, ``arm1.c[3]``)
    differ only in the plant's start values: the loop built for the first
    point is reused, with the new values (:func:`cosim.run.with_plant_parameters`);
    ``Master.run`` resets the blocks and initializes the plant anew at the start of
    every run, so a run does not see its predecessor. Any other difference
    (a gain, the step, the controller) builds a new loop, which replaces the kept one.
    """
    from cosim.run import assemble, with_plant_parameters

    key = _loop_key(scn, path)
    if _WORKER_LOOP and _WORKER_LOOP[0][0] == key:
        return with_plant_parameters(_WORKER_LOOP[0][1], scn)
    _WORKER_LOOP.clear()  # the old loop goes before the new one is built (its plant holds a library)
    asm = assemble(scn, fmu_path=path)
    _WORKER_LOOP.append((key, asm))
    return asm


def prime_worker(task: Mapping[str, Any], fmu_data: bytes) -> None:
    """Assemble this worker's kept loop for ``task`` (see :func:`worker_loop`) without running it.

    A point that cannot be assembled is left to its run, which records the error.
    """
    path = local_fmu(fmu_data, task["fmu_sha256"], task["fmu_name"])
    data = copy.deepcopy(dict(task["scenario"]))
    data["plant"]["fmu"] = str(path)
    try:
        worker_loop(Scenario(data, task["source"]), path)
    except (ValueError, TypeError, RuntimeError):
        release_worker_loop()


def release_worker_loop() -> None:
    """Drop this process's kept loop (the next point builds a new one)."""
    _WORKER_LOOP.clear()


def run_point(task: Mapping[str, Any], fmu_data: bytes, keep: bool = False) -> dict[str, Any]:
    """Run one point of a sweep (on a worker) and return its row as plain data.

    Parameters
    ----------
    task : mapping
        ``run``, ``point``, ``values``, ``scenario`` (the scenario table),
        ``source``, ``fmu_sha256``, ``fmu_name``.
    fmu_data : bytes
        The plant FMU.
    keep : bool
        Also return the recorded table and the run's metadata (``--keep-runs``).

    Returns
    -------
    dict
        The row of ``sweep.csv`` (and ``_result``/``_meta`` when ``keep``).

    Raises
    ------
    OSError, MemoryError
        Environmental errors of this worker, raised so that Dask retries the
        run (on any worker); every other error of the run is returned as a
        failed row.
    ValueError
        The FMU bytes do not match their hash (a corrupted transfer; retried too).
    """
    from cosim.metrics import summarize
    from cosim.run import metric_spec, run_assembly

    row: dict[str, Any] = {"run": task["run"], "point": task["point"], **task["values"],
                           "worker": f"{socket.gethostname()}:{os.getpid()}", "error": ""}
    row.update(dict.fromkeys(METRICS))
    path = local_fmu(fmu_data, task["fmu_sha256"], task["fmu_name"])
    data = copy.deepcopy(dict(task["scenario"]))
    data["plant"]["fmu"] = str(path)
    scn = Scenario(data, task["source"])
    try:
        asm = worker_loop(scn, path)
        result = run_assembly(asm, scn, f"run {task['run']}", show_progress=False)
    except (OSError, MemoryError):
        raise
    except Exception as exc:  # noqa: BLE001 - a failing point is a result of the sweep, not a crash of it
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
        return row
    if len(result.data) > 1:
        row.update(summarize(result.names, result.data, metric_spec(asm.meta, scn)))
    simulated = float(result.data[-1, 0] - result.data[0, 0]) if len(result.data) > 1 else 0.0
    row.update(simulated_time_s=simulated, wall_time_s=result.wall_time_s,
               real_time_factor=simulated / result.wall_time_s if result.wall_time_s > 0 else None)
    if result.completed:
        row["status"] = "ok"
    else:
        row.update(status="diverged" if result.steps >= 1 else "failed", error=result.message)
    row = {k: _cell(v) for k, v in row.items()}
    if keep:
        row["_result"] = result
        row["_meta"] = asm.meta
    return row


# -- the client side ------------------------------------------------------------------------


@dataclass
class SweepReport:
    """How a sweep went: its rows (all points of the sweep) and what this call ran."""

    rows: list[dict[str, Any]]
    ran: int
    skipped: int
    wall_time_s: float
    cluster: str
    counts: dict[str, int]
    out: Path
    startup_s: float = 0.0  # from the start of the call until the cluster was ready
    shutdown_s: float = 0.0  # closing the cluster (its worker processes) after the last run


def _previous(out: Path, plan: SweepPlan) -> dict[str, dict[str, Any]]:
    """Rows of an earlier run of this sweep in ``out``, by point; refuse another sweep's directory."""
    definition = out / DEFINITION
    if definition.is_file():
        try:
            old = json.loads(definition.read_text())
        except json.JSONDecodeError as exc:
            raise SweepError(f"--out {out}: {DEFINITION} is not valid JSON ({exc}); use another --out") from exc
        if old.get("scenario_hash") != plan.scenario_hash or old.get("keys") != plan.keys:
            raise SweepError(f"--out {out}: holds a sweep of another scenario or other keys "
                             f"(keys {old.get('keys')}, scenario hash {old.get('scenario_hash')}); "
                             "use another --out")
        if set(old.get("plants", {})) != set(plan.plants):
            print(f"tentacle-cosim sweep: warning: the plant FMU differs from the one of the finished rows in "
                  f"{out} (the toolchain changed?); they are kept; use another --out to recompute them",
                  file=sys.stderr)
    header, rows = read_table(out)
    if header and header != columns(plan.keys):
        raise SweepError(f"--out {out}: {TABLE} has other columns than this sweep; use another --out")
    return {r["point"]: r for r in rows}


class SchedulerUnreachable(OSError):
    """The ``--scheduler`` did not answer within the connect timeout."""


class _Cluster:
    """A Dask client on an existing scheduler, or on an embedded local cluster of processes."""

    def __init__(self, scheduler: str | None, workers: int | None, timeout: float = CONNECT_TIMEOUT_S) -> None:
        import logging

        from distributed import Client, LocalCluster

        self.cluster = None
        if scheduler:
            try:
                self.client = Client(scheduler, timeout=timeout)
            except OSError as exc:  # distributed: "Timed out trying to connect to ... after N s"
                raise SchedulerUnreachable(f"--scheduler {scheduler}: cannot connect within {timeout:g} s ({exc}); "
                                           "check the address, or use --connect-timeout") from None
            try:
                if workers:
                    self.client.wait_for_workers(workers, timeout=timeout)
                self.label = f"{scheduler} ({len(self.client.scheduler_info()['workers'])} workers)"
            except BaseException:
                self.client.close()
                raise
        else:
            import dask

            from cosim import worker_server

            n = workers or os.cpu_count() or 1
            environ = worker_environment()
            # Workers forked from a server that has imported the toolchain (cosim.worker_server): 0.15-0.2 s
            # of CPU each instead of about 1 s for a spawned interpreter's imports (measured).
            method = worker_server.start(environ)
            # No statistical profiler in the workers: it samples the running task's stack every 10 ms,
            # which slows a pure-Python loop like ours (measured 10-30 % of a run's CPU time).
            # And fewer wake-ups of a worker's event loop while a run holds the GIL: its tick (20 ms), memory
            # monitor (100 ms) and system monitor (500 ms) each take the GIL from the run; at 1-2 s an 8-point
            # sweep on 2 workers took 5-7 % less time (measured; the memory limit is then enforced within 2 s).
            # The worker processes start with SIGINT ignored (see worker_server.sigint_ignored).
            with dask.config.set({"distributed.worker.profile.enabled": False,
                                  "distributed.worker.multiprocessing-method": method,
                                  "distributed.admin.tick.interval": "1s",
                                  "distributed.worker.memory.monitor-interval": "2s",
                                  "distributed.admin.system-monitor.interval": "2s",
                                  "distributed.nanny.pre-spawn-environ": environ}), \
                    worker_server.sigint_ignored(), \
                    warnings.catch_warnings():
                # The in-process scheduler's HTTP server falls back to another port when 8787 is taken
                # (another cluster on this machine) and warns; the sweep does not use that server.
                warnings.filterwarnings("ignore", message="Port .* is already in use", category=UserWarning)
                self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                            dashboard_address=None, silence_logs=logging.ERROR)
            try:
                self.client = Client(self.cluster)
            except BaseException:
                self.cluster.close()
                raise
            self.label = f"local cluster of {n} worker processes"
        # Import the toolchain in the workers now, not in their first run (part of the start-up);
        # a worker without it installed is an error here, before anything runs.
        try:
            self.client.run(_import_toolchain)
        except ImportError as exc:
            self.close()
            raise SweepError(f"--scheduler {scheduler}: a worker cannot import the toolchain ({exc}); "
                             "install tentacle-cosim on the workers") from exc
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


def worker_environment() -> dict[str, str]:
    """Environment variables of the local cluster's worker processes, set before they start.

    Dask's ``distributed.nanny.pre-spawn-environ`` (one BLAS/OpenMP thread per
    worker) without its ``MALLOC_TRIM_THRESHOLD_ = 64 KiB``: glibc then hands every
    freed block above 64 KiB back to the system, and each step's and each metric's
    temporaries fault their pages in again: a point cost 0.9-1.2 s of CPU in a worker
    instead of 0.55-0.8 s (measured).
    """
    import dask
    import distributed  # noqa: F401 - registers Dask's distributed configuration

    return {k: str(v) for k, v in dask.config.get("distributed.nanny.pre-spawn-environ", {}).items()
            if k != "MALLOC_TRIM_THRESHOLD_"}


def _import_toolchain() -> None:
    """Run on every worker when the sweep connects: import what a run needs."""
    import fmpy  # noqa: F401

    import controllers.dsmc  # noqa: F401
    import controllers.force_distribution  # noqa: F401
    import controllers.trajectory  # noqa: F401
    import cosim.metrics  # noqa: F401
    import cosim.run  # noqa: F401


def _warm_up(point: Point, plant: Plant) -> None:
    """Assemble one point in the client: the controllers' C is then in the build cache for local workers."""
    from cosim.run import assemble

    try:
        asm = assemble(point.scenario, fmu_path=plant.path)
    except (ValueError, TypeError, RuntimeError):
        return  # the point fails on its worker too, and is recorded there
    asm.master.plant.close()


def _save_kept(out: Path, row: dict[str, Any], scn: Scenario) -> None:
    from cosim.run import metric_spec, save_run

    result, meta = row.pop("_result", None), row.pop("_meta", None)
    if result is None:
        return
    save_run(out / RUNS / row["point"], result, meta, scn, metric_spec(meta, scn),
             extra={"sweep": {"run": row["run"], "status": row["status"]}})


def run_sweep(plan: SweepPlan, out: str | Path, scheduler: str | None = None, workers: int | None = None,
              retries: int = 2, keep_runs: bool = False, show_progress: bool = True, figure: bool = True,
              on_result: Callable[[dict[str, Any]], None] | None = None,
              connect_timeout: float = CONNECT_TIMEOUT_S) -> SweepReport:
    """Run the points of ``plan`` not finished yet in ``out`` and write the results there.

    Parameters
    ----------
    plan : SweepPlan
        From :func:`plan_sweep`.
    out : str or Path
        Output directory (``sweep.csv``, ``sweep.json``, ``sweep.png``, ...).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``); default:
        an embedded local cluster.
    workers : int, optional
        Local cluster: number of worker processes (default: the CPU count,
        at most one per point to run). Existing scheduler: wait for this many
        workers before submitting.
    retries : int
        Dask retries of a run whose worker raised an environmental error.
    keep_runs : bool
        Also write every run's results into ``out/runs/POINT/``.
    show_progress : bool
        Progress bar on stderr.
    figure : bool
        Render ``sweep.png``.
    on_result : callable, optional
        Called with each new row (in the client) after it is written.
    connect_timeout : float
        Seconds to wait for the scheduler (and for ``workers`` workers).

    Returns
    -------
    SweepReport
    """
    from cosim.progress import Progress

    out = Path(out)
    previous = _previous(out, plan)
    current = {p.point for p in plan.points}
    rows: dict[str, dict[str, Any]] = {}
    pending: list[Point] = []
    for p in plan.points:
        old = previous.get(p.point)
        if old is not None:  # a failed row stays on record until its rerun replaces it
            rows[p.point] = {**old, **p.values, "run": p.run}
        if old is None or old.get("status") not in FINISHED:
            pending.append(p)
    # Rows of this scenario and keys for points outside this sweep (e.g. a smaller grid) are kept.
    extra = [r for pid, r in previous.items() if pid not in current]
    for i, r in enumerate(extra):
        rows[r["point"]] = {**r, "run": len(plan.points) + i}

    started = time.perf_counter()
    startup = shutdown = 0.0
    label = "none: every point finished before"
    cluster = None
    if pending:  # the cluster first: a scheduler that cannot be reached writes nothing
        n_local = min(workers or os.cpu_count() or 1, len(pending)) if not scheduler else workers
        if scheduler:
            _log.info("sweep: connecting to %s (timeout %g s) ...", scheduler, connect_timeout)
        cluster = _Cluster(scheduler, n_local, connect_timeout)
        label = cluster.label
        try:
            _warm_up(pending[0], plan.plants[pending[0].plant])  # before any run is submitted
            # Every worker assembles the loop of the first point now (imports, IK start, compiled C loaded,
            # FMU instantiated): part of the start-up; points that differ in plant parameters only reuse it.
            first = pending[0]
            cluster.client.run(prime_worker, point_task(plan, first), plan.plants[first.plant].data)
        except BaseException:
            cluster.close()
            raise
        startup = time.perf_counter() - started

    definition = plan.definition()
    progress = Progress("sweep", show_progress)
    try:
        out.mkdir(parents=True, exist_ok=True)
        write_atomic(out / "scenario.toml", f"# base scenario of the sweep (from {plan.base.source})\n"
                     + plan.base.to_toml())
        write_json(out / UNITS, {"run": None, "point": None, **plan.units, **METRICS,
                                 "status": None, "error": None, "worker": None})
        write_json(out / DEFINITION, {**definition, "status": "running", "cluster": label})
        write_table(out, plan.keys, list(rows.values()))
        if cluster is not None:
            _log.info("sweep: %d of %d points to run on %s", len(pending), len(plan.points), label)
            try:
                _execute(cluster.client, plan, pending, rows, out, retries, keep_runs, progress, on_result)
            except KeyboardInterrupt:
                write_table(out, plan.keys, list(rows.values()))
                write_json(out / DEFINITION, {**definition, "status": "interrupted", "cluster": label})
                raise
    finally:
        if cluster is not None:
            closing = time.perf_counter()
            cluster.close()
            shutdown = time.perf_counter() - closing
    wall = time.perf_counter() - started
    all_rows = sorted(rows.values(), key=lambda r: r["run"])
    sweep_rows = [rows[p.point] for p in plan.points if p.point in rows]
    counts = {s: sum(r.get("status") == s for r in sweep_rows) for s in STATUSES}
    progress.done(f"{len(pending)} run, {len(plan.points) - len(pending)} finished before; "
                  + ", ".join(f"{v} {k}" for k, v in counts.items()) + f" in {wall:.1f} s")
    write_json(out / DEFINITION, {**definition, "status": "complete", "cluster": label, "ran": len(pending),
                                  "skipped": len(plan.points) - len(pending), "counts": counts,
                                  "wall_time_s": wall, "startup_s": startup, "shutdown_s": shutdown})
    if figure:
        plot_sweep(out)
    return SweepReport(all_rows, len(pending), len(plan.points) - len(pending), wall, label, counts, out,
                       startup, shutdown)


def _execute(client: Any, plan: SweepPlan, pending: Sequence[Point], rows: dict[str, dict[str, Any]], out: Path,
             retries: int, keep_runs: bool, progress: Any,
             on_result: Callable[[dict[str, Any]], None] | None) -> None:
    """Submit the pending points and record each row as it comes (``rows`` is updated in place)."""
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]
    futures = []
    by_point = {p.point: p for p in plan.points}
    try:
        payloads = {sha: client.submit(_fmu_payload, p.data, key=f"tentacle-fmu-{sha[:16]}-{token}", pure=False)
                    for sha, p in plan.plants.items()}
        for i, p in enumerate(pending):
            task = point_task(plan, p)
            futures.append(client.submit(run_point, task, payloads[p.plant], keep_runs, retries=retries,
                                         key=f"tentacle-run-{p.run}-{p.point[:12]}-{token}", pure=False,
                                         priority=len(pending) - i))  # in run order, as far as it goes
        key_to_point = {f.key: p for f, p in zip(futures, pending, strict=True)}
        done, last_write = 0, 0.0
        progress(0.0)
        # with_results: each result is fetched on its own, so a run rescheduled after a lost
        # worker does not hold back the rows of the runs that finish meanwhile.
        for fut, result in as_completed(futures, with_results=True, raise_errors=False):
            p = key_to_point[fut.key]
            row = _collect(result, p)
            if keep_runs:
                _save_kept(out, row, by_point[p.point].scenario)
            rows[p.point] = row
            done += 1
            now = time.perf_counter()
            # Every row as it comes; a big table at most once a second (and at the end).
            if len(rows) < 2000 or now - last_write >= 1.0 or done == len(pending):
                write_table(out, plan.keys, list(rows.values()))
                last_write = now
            fut.release()
            progress.label = f"sweep {done}/{len(pending)}"
            progress(done / len(pending))
            if on_result is not None:
                on_result(row)
    except BaseException:
        for f in futures:
            f.cancel()
        raise


def _collect(result: Any, p: Point) -> dict[str, Any]:
    """The row of a finished run; a task that erred, or was lost or cancelled, becomes a failed row."""
    if isinstance(result, dict):
        return result
    if isinstance(result, tuple) and len(result) == 3 and isinstance(result[1], BaseException):
        result = result[1]  # (type, exception, traceback) of a task that raised
    text = f"{type(result).__name__}: {result}" if isinstance(result, BaseException) else repr(result)
    if isinstance(result, BaseException) and type(result).__name__ == "CancelledError":
        text = f"{text} (the scheduler lost or cancelled the run)"
    return {"run": p.run, "point": p.point, **p.values, **dict.fromkeys(METRICS), "worker": "",
            "status": "failed", "error": text}


# -- the figure --------------------------------------------------------------------------------

#: (metric, title, scale, kind). Kinds: "error"/"ratio" (reference line, log when spread), "force" (f_max line),
#: "drift" (log, against metrics.max_drift), "steps" (a time resolved only to the step), "mass" (true mass line),
#: "machine" (a figure of the computer, not of the physics).
_PANELS = [
    ("rms_error_cycle1_m", "RMS error, 1st cycle [mm]", 1e3, "error"),
    ("rms_error_cycle2_m", "RMS error, 2nd cycle [mm]", 1e3, "error"),
    ("cycle2_over_cycle1", "2nd cycle / 1st cycle", 1.0, "ratio"),
    ("max_abs_force_N", "max |F| [N]", 1.0, "force"),
    ("max_constraint_drift_m", "max constraint drift [m] (log)", 1.0, "drift"),
    ("reach_time_s", "reach time [s]", 1.0, "steps"),
    ("mass_estimate_final_kg", "final load-mass estimate [kg]", 1.0, "mass"),
    ("real_time_factor", "real-time factor (this machine's wall clock)", 1.0, "machine"),
]
#: The reference lines of the error and ratio panels: issue 4's acceptance (1 mm, 10 %).
_ERROR_LINE_MM, _RATIO_LINE = 1.0, 0.1


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _scenario_values(out: Path) -> dict[str, float]:
    """``f_max``, ``max_drift`` and ``step`` from the sweep's ``scenario.toml`` (those present)."""
    path = out / "scenario.toml"
    if not path.is_file():
        return {}
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError:
        return {}
    found = {}
    for name, (section, key) in {"f_max": ("force_distribution", "f_max"), "max_drift": ("metrics", "max_drift"),
                                 "step": ("simulation", "step")}.items():
        value = data.get(section, {}).get(key)
        if _is_number(value):
            found[name] = float(value)
    return found


def _log_ticks(ax: Any) -> None:
    """Label a log axis spanning under two decades at 1, 2, 5 x 10^k (else it may show one or two labels)."""
    import matplotlib.ticker as mticker

    lo, hi = ax.get_ylim()
    if lo > 0 and math.log10(hi / lo) < 2:
        ax.yaxis.set_major_locator(mticker.LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(mticker.FuncFormatter(lambda v, _pos: f"{v:g}"))
        ax.yaxis.set_minor_formatter(mticker.NullFormatter())


def _sweep_title(definition: dict[str, Any], keys: list[str], rows: list[dict[str, Any]]) -> str:
    scenario = str(definition.get("scenario") or "a scenario")
    n_ok = sum(r["status"] == "ok" for r in rows)
    return f"sweep of {scenario} over {', '.join(keys)}: {len(rows)} runs, {n_ok} ok"


def plot_sweep(out: str | Path) -> Path:
    """Render ``sweep.png`` from ``sweep.csv`` and ``sweep.json`` in ``out`` (see :func:`sweep_figure`).

    Parameters
    ----------
    out : str or Path
        A directory written by :func:`run_sweep`.

    Returns
    -------
    Path
        The figure.
    """
    import matplotlib.pyplot as plt

    fig = sweep_figure(out)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_atomic(Path(out) / FIGURE, buf.getvalue())
    return Path(out) / FIGURE


def sweep_figure(out: str | Path) -> Any:
    """The figure of ``sweep.png``, from ``sweep.csv`` and ``sweep.json`` in ``out``.

    Each metric against the first parameter; one line per combination of the
    other parameters (up to 8, else one scatter); failed and diverged points as
    marks on the axis. A 1 mm line on the error panels, 10 % on the cycle ratio,
    ``force_distribution.f_max`` on the force panel, the divergence limit
    ``metrics.max_drift`` on the (logarithmic) drift panel, the true mass beside
    the final load-mass estimate when the first key is ``object.m``. Error panels
    go logarithmic when the values and their reference line span more than a
    decade. The reach time is resolved to the step only (points, the step as
    error bars); the real-time factor is a figure of the machine (grey bars).

    Parameters
    ----------
    out : str or Path
        A directory written by :func:`run_sweep`.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.transforms import blended_transform_factory

    out = Path(out)
    definition = json.loads((out / DEFINITION).read_text())
    keys: list[str] = definition["keys"]
    units = definition.get("units", {})
    _, rows = read_table(out)
    first, others = keys[0], keys[1:]
    xs = [r[first] for r in rows]
    numeric = all(_is_number(x) for x in xs)
    categories = sorted({str(x) for x in xs}) if not numeric else []

    def xpos(v: Any) -> float:
        return float(v) if numeric else float(categories.index(str(v)))

    scn = _scenario_values(out)
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in others), []).append(r)
    as_lines = len(groups) <= 8 and definition.get("mode") == "grid"
    fig, axes = plt.subplots(2, 4, figsize=(17, 7), layout="constrained", sharex=True)
    all_x = [xpos(x) for x in xs]
    bar_width = 0.6 * (min(np.diff(sorted(set(all_x)))) if len(set(all_x)) > 1 else 1.0)
    for ax, (metric, title, scale, kind) in zip(axes.flat, _PANELS, strict=True):
        for combo, grp in (groups.items() if as_lines else [((), rows)]):
            ok = sorted((r for r in grp if r["status"] == "ok" and r.get(metric) is not None),
                        key=lambda r: xpos(r[first]))
            if not ok:
                continue
            x = [xpos(r[first]) for r in ok]
            y = [r[metric] * scale for r in ok]
            label = (", ".join(f"{k}={v}" for k, v in zip(others, combo, strict=True)) or None) if as_lines else None
            if kind == "machine":
                ax.bar(x, y, width=bar_width / max(1, len(groups) if as_lines else 1), color="0.6", label=label)
            elif kind == "steps":
                ax.errorbar(x, y, yerr=scn.get("step", 0.0), fmt="o", ms=4, capsize=3, label=label)
            elif kind == "drift":
                ax.plot(x, y, "o", ms=4, label=label)
            elif as_lines:
                ax.plot(x, y, "o-", ms=4, label=label)
            else:
                ax.plot(x, y, "o", ms=3, alpha=0.7)
        trans = blended_transform_factory(ax.transData, ax.transAxes)
        for status, color in (("diverged", "tab:orange"), ("failed", "tab:red")):
            bad = [xpos(r[first]) for r in rows if r["status"] == status]
            if bad:
                ax.plot(bad, [0.02] * len(bad), "x", color=color, transform=trans, ms=8, label=status)
        values = [r[metric] * scale for r in rows if r["status"] == "ok" and r.get(metric) is not None]
        if not values:
            note = ("no value: the runs are shorter than the cycle" if "cycle" in metric
                    else "no value: load estimation off" if kind == "mass" else "no value")
            ax.text(0.5, 0.5, note, ha="center", va="center", transform=ax.transAxes, fontsize=8, color="0.4")
            ax.set_yticks([])
        line = {"error": (_ERROR_LINE_MM, "1 mm"), "ratio": (_RATIO_LINE, "10 %")}.get(kind)
        if kind == "drift" and "max_drift" in scn:
            line = (scn["max_drift"], f"divergence limit {scn['max_drift']:g} m")
        if line:
            ax.axhline(line[0], color="k", ls="--", lw=1, label=line[1])
        if kind == "force" and "f_max" in scn:
            ax.axhline(scn["f_max"], color="k", ls="--", lw=1, label=f"f_max = {scn['f_max']:g} N")
        if kind == "mass" and values and first == "object.m" and numeric:
            lo, hi = min(xs), max(xs)
            ax.plot([lo, hi], [lo, hi], "k:", lw=1, label="true mass")
        spread = values + [line[0]] if line else values  # keep the reference line and the values readable
        if values and min(values) > 0 and (kind == "drift" or (kind in ("error", "ratio")
                                                                 and max(spread) > 10 * min(values))):
            ax.set_yscale("log")
            if kind == "drift":
                ax.set_ylim(min(values) / 10, 10 * max(spread))
            _log_ticks(ax)
        elif values and kind not in ("error", "ratio", "drift"):
            ax.ticklabel_format(axis="y", useOffset=False)
        if kind == "steps" and values and "step" in scn:
            ax.text(0.02, 0.97, f"resolved to the step h = {scn['step']:g} s (bars: +/- h)", transform=ax.transAxes,
                    va="top", fontsize=7, color="0.35")
        unit = units.get(first)
        ax.set_xlabel(f"{first} [{unit}]" if unit else first)
        ax.xaxis.set_tick_params(labelbottom=True)
        ax.set_title(title, fontsize=10, color="0.35" if kind == "machine" else "black")
        if not numeric:
            ax.set_xticks(range(len(categories)), categories)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.suptitle(_sweep_title(definition, keys, rows), fontsize=11)
    return fig


# -- the command -----------------------------------------------------------------------------


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _cmd_sweep(args: argparse.Namespace) -> int:
    if args.scheduler is not None and not args.scheduler.strip():
        raise SweepError("--scheduler: expected an address like tcp://host:8786")
    from cosim.run import verify_build_cache

    if args.scheduler is None:  # the local workers' fork server imports the toolchain while the plan is made
        from cosim import worker_server

        worker_server.start(worker_environment())
    verify_build_cache()  # writable, no corrupt entry: before the plan builds the FMU
    plan = plan_sweep(args.scenario, args.grid or [], args.set or [], args.samples, args.seed,
                      max_points=args.max_points)
    try:
        report = run_sweep(plan, args.out, scheduler=args.scheduler, workers=args.workers, retries=args.retries,
                           keep_runs=args.keep_runs, show_progress=not args.quiet, figure=not args.no_figure,
                           connect_timeout=args.connect_timeout)
    except KeyboardInterrupt:
        print(f"tentacle-cosim sweep: interrupted; finished runs are in {args.out}/{TABLE}", file=sys.stderr)
        return 130
    keys = plan.keys
    shown = [p.point for p in plan.points]
    by_point = {r["point"]: r for r in report.rows}
    head = ["run", *keys, "rms_error_cycle2_m", "max_abs_force_N", "status"]
    lines = [head] + [[_fmt(by_point[pid].get(c)) for c in head] for pid in shown[:50] if pid in by_point]
    widths = [max(len(line[i]) for line in lines) for i in range(len(head))]
    for line in lines:
        print("  ".join(s.rjust(w) for s, w in zip(line, widths, strict=True)))
    if len(shown) > 50:
        print(f"... {len(shown) - 50} more rows in {TABLE}")
    counts = ", ".join(f"{v} {k}" for k, v in report.counts.items())
    print(f"{len(shown)} points: {counts} ({report.ran} run now, {report.skipped} finished before, "
          f"{report.wall_time_s:.1f} s on {report.cluster})")
    print(f"results in {report.out}/ ({TABLE}, {DEFINITION}" + ("" if args.no_figure else f", {FIGURE}") + ")")
    for pid in shown:
        r = by_point.get(pid, {})
        if r.get("status") != "ok":
            print(f"run {r.get('run')} {r.get('status')}: {r.get('error')}", file=sys.stderr)
    return 0 if report.counts["ok"] == len(shown) else 1


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``sweep`` command to the ``tentacle-cosim`` sub-parsers ``sub``."""
    from cosim.cli import int_option, positive_float_option

    s = sub.add_parser(
        "sweep", allow_abbrev=False, formatter_class=argparse.RawDescriptionHelpFormatter,
        help="run a scenario over a parameter grid or Monte Carlo sample, on Dask",
        description="Run the closed-loop scenario for every point of a parameter grid (or a Monte Carlo\n"
                    "sample) on an embedded local Dask cluster, or on an existing one (--scheduler).\n"
                    "Re-running with the same --out skips the finished runs.",
        epilog="examples:\n"
               "  tentacle-cosim sweep --grid object.m=0.8:1.4:13 --out sweep-mass\n"
               "  tentacle-cosim sweep --grid object.m=0.8,1.4 --grid controller.gains.v2=5,10 --out grid\n"
               "  tentacle-cosim sweep --grid object.m=0.8:1.4 --grid force_distribution.mu=0.8:1.2 \\\n"
               "                       --samples 100 --seed 1 --scheduler tcp://host:8786 --out mc\n"
               "exit status: 0 every run ok, 1 some run failed or diverged, 2 a bad option (or the scheduler\n"
               "cannot be reached), 130 interrupted (SIGINT/SIGTERM: finished runs are kept; run the same\n"
               "command again to resume).")
    s.add_argument("scenario", nargs="?", help="built-in scenario name or TOML file (default: paper)")
    s.add_argument("--grid", action="append", metavar="KEY=SPEC", required=True,
                   help="KEY=START:STOP:COUNT (inclusive) or KEY=V1,V2,...; several give the product; "
                        "with --samples a range is KEY=LO:HI. KEY: a scenario key (section.key) or an "
                        "FMU parameter (object.m, arm1.c[3])")
    s.add_argument("--samples", type=int_option("--samples", 1), metavar="N",
                   help="Monte Carlo: N points drawn uniformly (ranges LO:HI, or among the listed values)")
    s.add_argument("--seed", type=int, metavar="S", help="Monte Carlo seed (default 0)")
    s.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://host:8786 "
                   "(default: an embedded local cluster)")
    s.add_argument("--connect-timeout", type=positive_float_option("--connect-timeout"), default=CONNECT_TIMEOUT_S,
                   metavar="SECONDS",
                   help=f"with --scheduler: seconds to wait for the scheduler and the workers (default "
                        f"{CONNECT_TIMEOUT_S:g})")
    s.add_argument("--max-points", type=int_option("--max-points", 1), default=MAX_POINTS, metavar="N",
                   help=f"refuse a sweep of more than N points (default {MAX_POINTS})")
    s.add_argument("--workers", type=int_option("--workers", 1), metavar="N",
                   help="local cluster: worker processes (default: the CPU count); with --scheduler: wait "
                        "for N workers")
    s.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario value for every point, e.g. --set simulation.stop=5 (repeatable)")
    s.add_argument("--out", required=True, help="output directory; re-running with it skips finished runs")
    s.add_argument("--keep-runs", action="store_true", help="also write each run's results into OUT/runs/POINT/")
    s.add_argument("--retries", type=int_option("--retries", 0), default=2,
                   help="Dask retries of a run whose worker hit an environmental error (default 2)")
    s.add_argument("--no-figure", action="store_true", help="skip sweep.png")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bar or status lines")
    s.set_defaults(func=_cmd_sweep)
