"""Planning a sweep: the ``--grid`` options, their points, and the validated plan.

:func:`plan_sweep` parses the options, makes every point's scenario, builds
the plant FMU(s) and checks every point (FMU parameter names and ranges, the
blocks' configurations) before anything runs; the point ids and the scenario
hash by which a re-run recognizes finished points are made here too.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import re
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from difflib import get_close_matches
from pathlib import Path
from typing import Any

import numpy as np

from cosim.scenario import SCHEMA, Scenario, ScenarioError, key_target, load, parse_set
from cosim.sweep_table import columns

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
    from cosim.assembly import block_configs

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
    from cosim.assembly import plant_fmu_path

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
