"""Scenario files (TOML): one validated description of a whole run.

The paper scenario ships as ``cosim/scenarios/paper.toml`` and is the default.
A bad file gets one error that names the key and what was expected, before
anything is built, run or written. The sub-tables ``[trajectory]``,
``[controller.gains]`` and ``[force_distribution]`` are validated by the
configuration classes of the blocks they configure.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

PAPER_SCENARIO = "paper.toml"


class ScenarioError(ValueError):
    """A scenario key is unknown, of the wrong type or out of its range."""


# Keys of the sections the scenario module validates itself: key -> (type, check, description).
_Check = tuple[type | tuple[type, ...], Any, str]


def _range(lo: float | None = None, hi: float | None = None, strict_lo: bool = False):
    def check(v: float) -> bool:
        if isinstance(v, float) and not math.isfinite(v):
            return False
        if lo is not None and (v <= lo if strict_lo else v < lo):
            return False
        return hi is None or v <= hi

    return check


def _one_of(*options: str):
    return lambda v: v in options


def _finite_numbers(v: Any, depth: int, positive: bool = False) -> bool:
    """A finite number, or a (nested, up to ``depth``) list of finite numbers."""
    if isinstance(v, bool):
        return False
    if isinstance(v, int | float):
        return math.isfinite(v) and (v > 0 or not positive)
    if isinstance(v, list) and depth > 0:
        return len(v) > 0 and all(_finite_numbers(x, depth - 1, positive) for x in v)
    return False


_NUM = (int, float)
SCHEMA: dict[str, dict[str, _Check]] = {
    "simulation": {
        "step": (_NUM, _range(0, 1, strict_lo=True), "a communication step in (0, 1] s"),
        "stop": (_NUM, _range(0, 1e6, strict_lo=True), "a positive stop time in s"),
        "ordering": (str, _one_of("gauss-seidel", "jacobi"), "'gauss-seidel' or 'jacobi'"),
        "controller_every": (int, _range(1, 1000), "an integer 1..1000"),
    },
    "plant": {
        "arm_model": (str, _one_of("lightweight", "distributed"), "'lightweight' or 'distributed'"),
        "arms": (int, _range(1, 4), "an integer 1..4"),
        "segments": (int, _range(1, 50), "an integer 1..50"),
        "fmi": (str, _one_of("2", "3"), "'2' or '3'"),
        "fmu": (str, lambda v: True, "a path to an .fmu file, or '' to build one"),
        "parameters": (dict, lambda v: True, "a table of FMU parameter values"),
        "arm_mass_scale": (_NUM, _range(0, 100, strict_lo=True),
                           "a factor in (0, 100] on the distributed arms' element masses"),
        "arm_damping_scale": (_NUM, _range(0, 100), "a factor in [0, 100] on the distributed arms' damping"),
    },
    "object": {
        "length": (_NUM, _range(0, 10, strict_lo=True), "a positive length in m"),
    },
    "controller": {
        "type": (str, _one_of("dsmc", "conventional"), "'dsmc' or 'conventional'"),
        "compare_conventional": (bool, lambda v: True, "true or false"),
        "gains": (dict, lambda v: True, "a table of controller gains"),
        "model": (str, _one_of("auto", "constant", "plant"), "'auto', 'constant' or 'plant'"),
        "arm": (dict, lambda v: True, "a table of the controller's arm model (m, c, g)"),
    },
    "metrics": {
        "arm": (int, _range(1, 4), "an arm number 1..4"),
        "element": (int, _range(1, 50), "an element number 1..50"),
        "reach_radius": (_NUM, _range(0, None, strict_lo=True), "a positive radius"),
        "max_drift": (_NUM, _range(0, None, strict_lo=True), "a positive drift bound in m"),
    },
    "load_estimation": {
        "enabled": (bool, lambda v: True, "true or false"),
        "time_constant": (_NUM, _range(0, 10, strict_lo=True), "a filter time constant in (0, 10] s"),
        "min_mass": (_NUM, _range(0, None, strict_lo=True), "a positive mass in kg"),
        "max_mass": (_NUM, _range(0, None, strict_lo=True), "a positive mass in kg"),
    },
    "output": {
        "animation": (bool, lambda v: True, "true or false"),
    },
    "analysis": {
        "h": ((int, float, list), lambda v: _finite_numbers(v, depth=2),
              "a number or an array of numbers (per element, or per arm and element) in N.m/rad"),
        "points_per_cycle": (int, _range(4, 1000), "an integer 4..1000"),
        "compare_mu": (list, lambda v: len(v) <= 8 and all(_finite_numbers(x, depth=0, positive=True) for x in v),
                       "a list of at most 8 friction coefficients > 0 (may be empty)"),
    },
}
DELEGATED = ("trajectory", "force_distribution")


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: the raw table and where it came from."""

    data: dict[str, Any]
    source: str

    def get(self, section: str, key: str) -> Any:
        return self.data[section][key]

    def to_toml(self) -> str:
        return dump_toml(self.data)


def default_text() -> str:
    return resources.files("cosim").joinpath("scenarios", PAPER_SCENARIO).read_text()


def _defaults() -> dict[str, Any]:
    return tomllib.loads(default_text())


def _merge(base: dict[str, Any], over: Mapping[str, Any], path: str = "") -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in over.items():
        where = f"{path}{key}"
        if path == "" and key not in SCHEMA and key not in DELEGATED:
            raise ScenarioError(f"{where}: unknown section; expected one of {sorted([*SCHEMA, *DELEGATED])}")
        if isinstance(value, Mapping) and isinstance(out.get(key), dict) and key not in ("parameters",):
            out[key] = _merge(out[key], value, where + ".")
        elif isinstance(value, Mapping) and key == "parameters":
            out[key] = {**out.get(key, {}), **value}
        else:
            out[key] = copy.deepcopy(value)
    return out


def validate(data: Mapping[str, Any]) -> None:
    """Check every key of the sections this module owns (the rest when building)."""
    for section, keys in data.items():
        if section in DELEGATED:
            if not isinstance(keys, Mapping):
                raise ScenarioError(f"{section}: expected a table, got {type(keys).__name__}")
            continue
        if section not in SCHEMA:
            raise ScenarioError(f"{section}: unknown section; expected one of {sorted([*SCHEMA, *DELEGATED])}")
        if not isinstance(keys, Mapping):
            raise ScenarioError(f"{section}: expected a table, got {type(keys).__name__}")
        schema = SCHEMA[section]
        for key, value in keys.items():
            if key not in schema:
                from difflib import get_close_matches

                close = get_close_matches(key, list(schema), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ScenarioError(f"{section}.{key}: unknown key{hint}; expected one of {sorted(schema)}")
            types, check, expected = schema[key]
            if isinstance(value, bool) and types is not bool and bool not in (
                    types if isinstance(types, tuple) else (types,)):
                raise ScenarioError(f"{section}.{key}: expected {expected}, got {value!r}")
            if not isinstance(value, types) or not check(value):
                raise ScenarioError(f"{section}.{key}: expected {expected}, got {value!r}")
    params = data.get("plant", {}).get("parameters", {})
    for name, value in params.items():
        if isinstance(value, bool) or not isinstance(value, _NUM) or not math.isfinite(value):
            raise ScenarioError(f"plant.parameters.{name}: expected a finite number, got {value!r}")
    fmu = data.get("plant", {}).get("fmu", "")
    if fmu and not Path(fmu).is_file():
        raise ScenarioError(f"plant.fmu: expected an existing .fmu file, got {fmu!r}")


def load(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Load a scenario file over the paper defaults (None: the paper scenario itself).

    A scenario file may set any subset of keys; the rest keep the paper's values.
    """
    base = _defaults()
    source = "paper scenario (built in)"
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ScenarioError(f"scenario: expected an existing TOML file, got {str(path)!r}")
        try:
            user = tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"{p}: not valid TOML: {exc}") from exc
        base = _merge(base, user)
        source = str(p)
    if overrides:
        base = _merge(base, overrides)
    validate(base)
    return Scenario(derive_defaults(base), source)


#: Plant solver for the distributed-mass arms, unless ``plant.parameters`` sets it (see derive_defaults).
DISTRIBUTED_SOLVER = {"solver.method": 0.0, "solver.h": 5e-4}


def derive_defaults(data: Mapping[str, Any]) -> dict[str, Any]:
    """Resolve the values that follow from other keys; the scenario as run shows the result.

    * ``controller.model = "auto"``: ``"plant"`` (feed-forward from the controller's copy of
      model (1), :mod:`controllers.model_based`) for ``plant.arm_model = "distributed"``,
      ``"constant"`` (the paper's law) for ``"lightweight"``.
    * ``plant.arm_model = "distributed"``: the solver settings of :data:`DISTRIBUTED_SOLVER`
      for those ``plant.parameters`` not set.
    """
    out = copy.deepcopy(dict(data))
    distributed = out["plant"]["arm_model"] == "distributed"
    if out["controller"].get("model", "auto") == "auto":
        out["controller"]["model"] = "plant" if distributed else "constant"
    if distributed:
        params = out["plant"].setdefault("parameters", {})
        for name, value in DISTRIBUTED_SOLVER.items():
            params.setdefault(name, value)
    return out


def parse_set(assignments: list[str]) -> dict[str, Any]:
    """``["object.length=0.25", "plant.parameters.object.m=1.4"]`` -> nested overrides.

    Values are read as TOML values (numbers, booleans, quoted strings); a bare
    word is taken as a string. ``plant.parameters.<name>`` takes the rest of the
    key as the FMU parameter name.
    """
    out: dict[str, Any] = {}
    for item in assignments:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ScenarioError(f"--set: expected key=value, got {item!r}")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        parts = key.split(".")
        section_schema = SCHEMA.get(parts[0], {}) if len(parts) == 2 else {}
        if parts[-1] in section_schema and section_schema[parts[-1]][0] is str:
            value = text.strip().strip('"')  # a string key: --set plant.fmi=3 means "3"
        if parts[:2] == ["plant", "parameters"] and len(parts) > 2:
            parts = ["plant", "parameters", ".".join(parts[2:])]
        elif parts[:2] == ["controller", "gains"] and len(parts) > 2:
            parts = ["controller", "gains", ".".join(parts[2:])]
        if len(parts) < 2:
            raise ScenarioError(f"--set {key}: expected section.key, got {key!r}")
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return out


def dump_toml(data: Mapping[str, Any]) -> str:
    """Write a scenario table back as TOML (tables of scalars and arrays only)."""
    lines: list[str] = []

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list | tuple):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        raise ScenarioError(f"cannot write {v!r} to TOML")

    def key(k: str) -> str:
        return k if k.replace("_", "").replace("-", "").isalnum() else scalar(k)

    def table(prefix: str, t: Mapping[str, Any]) -> None:
        plain = {k: v for k, v in t.items() if not isinstance(v, Mapping)}
        subs = {k: v for k, v in t.items() if isinstance(v, Mapping)}
        if prefix:
            lines.append(f"[{prefix}]")
        for k, v in plain.items():
            lines.append(f"{key(k)} = {scalar(v)}")
        lines.append("")
        for k, v in subs.items():
            table(f"{prefix}.{key(k)}" if prefix else key(k), v)

    table("", data)
    return "\n".join(lines)
