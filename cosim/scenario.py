"""Scenario files (TOML): one validated description of a whole run.

Built-in scenarios ship under ``cosim/scenarios/`` and are named by their file
stem (``paper``, ``paper-table3``, ...; :func:`builtin_names`); ``paper`` is
the default. A scenario names the scenario it starts from with the top-level
key ``base`` (default ``"paper"``; the ``paper`` file itself is the root) and
gets that scenario's values for every key it leaves out. The top-level key
``description`` is a one-line summary (``tentacle-cosim scenarios``).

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

DEFAULT_SCENARIO = "paper"
#: Top-level keys that are not sections.
TOP_LEVEL = ("base", "description")
#: Keys of [trajectory] and [force_distribution] that other sections fix (the blocks get them from there).
DERIVED_KEYS = {
    "trajectory": {"n_arms": "plant.arms", "n_segments": "plant.segments", "object_length": "object.length",
                   "q0": "start.ik (and the arms' start angles follow from [start])"},
    "force_distribution": {"n_contacts": "plant.arms", "object_length": "object.length"},
}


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


def _user_type(v: str) -> bool:
    from cosim.user_blocks import is_user_type

    return is_user_type(v)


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
        "type": (str, lambda v: v in ("dsmc", "conventional") or _user_type(v),
                 "'dsmc', 'conventional' or a block class 'module:Class' / 'file.py:Class'"),
        "options": (dict, lambda v: True, "a table of keyword arguments of the controller.type class"),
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
    "start": {
        "ik": (str, _one_of("periodic", "table3"),
               "'periodic' (q_d(0) on the IK's periodic orbit) or 'table3' (the paper's Table 3 angles)"),
        "bend": (list, lambda v: len(v) > 0 and all(x in (-1, 1) and not isinstance(x, bool) for x in v),
                 "a list of -1 (clockwise) or +1 (counter-clockwise), one per arm"),
        "object_offset": (list, lambda v: len(v) == 2 and _finite_numbers(v, depth=1),
                          "[dx, dz]: the object's start offset from the path's start in m"),
    },
    "output": {
        "animation": (bool, lambda v: True, "true or false"),
        "interval": (_NUM, _range(0, 1e3), "an output interval in [0, 1000] s (0: every communication step)"),
        "every_step_until": (_NUM, _range(0, None), "a time >= 0 in s up to which every step is written"),
        "digits": (int, _range(6, 17), "an integer 6..17 (significant digits of results.csv; 17: exact)"),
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


def _builtin_dir() -> Any:
    return resources.files("cosim").joinpath("scenarios")


def builtin_names() -> list[str]:
    """The names of the built-in scenarios (``paper`` first)."""
    names = sorted(p.name[:-5] for p in _builtin_dir().iterdir() if p.name.endswith(".toml"))
    return sorted(names, key=lambda n: (n != DEFAULT_SCENARIO, n))


def builtin_text(name: str) -> str:
    """The TOML text of the built-in scenario ``name``."""
    if name not in builtin_names():
        raise ScenarioError(f"scenario: expected a built-in scenario name {builtin_names()} or a TOML file, "
                            f"got {name!r}")
    return _builtin_dir().joinpath(f"{name}.toml").read_text()


def default_text() -> str:
    """The TOML text of the default (``paper``) scenario."""
    return builtin_text(DEFAULT_SCENARIO)


def describe_builtins() -> list[tuple[str, str]]:
    """``(name, description)`` of every built-in scenario."""
    return [(n, str(tomllib.loads(builtin_text(n)).get("description", ""))) for n in builtin_names()]


def _parse(text: str, where: str) -> dict[str, Any]:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where}: not valid TOML: {exc}") from exc
    for key in TOP_LEVEL:
        if key in data and not isinstance(data[key], str):
            raise ScenarioError(f"{where}: {key}: expected a string, got {data[key]!r}")
    return data


def _read_file(path: Path) -> dict[str, Any]:
    """Read a user's scenario file: an empty or non-text file is an error naming it."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"scenario {str(path)!r}: cannot be read: {exc.strerror}") from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"scenario {str(path)!r}: expected a UTF-8 TOML text file, got binary data "
                            f"(byte {exc.start})") from exc
    if "\x00" in text:
        raise ScenarioError(f"scenario {str(path)!r}: expected a UTF-8 TOML text file, got binary data (NUL bytes)")
    data = _parse(text, f"scenario {str(path)!r}")
    if not any(k != "description" for k in data):
        raise ScenarioError(f"scenario {str(path)!r}: the file sets nothing; expected at least a base or a "
                            f"section (e.g. base = \"paper\")")
    return data


def _resolve(name: str, chain: tuple[str, ...] = ()) -> dict[str, Any]:
    """The full table of the built-in ``name``, its ``base`` chain merged under it."""
    if name in chain:
        raise ScenarioError(f"scenario {name!r}: base chain loops ({' -> '.join((*chain, name))})")
    data = _parse(builtin_text(name), f"built-in scenario {name!r}")
    return _over_base(data, (*chain, name))


def _over_base(data: dict[str, Any], chain: tuple[str, ...]) -> dict[str, Any]:
    base = data.get("base")
    if base is None and chain[-1:] == (DEFAULT_SCENARIO,):
        return {k: v for k, v in data.items() if k != "base"}  # the root
    base_table = _resolve(base if base is not None else DEFAULT_SCENARIO, chain)
    body = {k: v for k, v in data.items() if k not in TOP_LEVEL}
    merged = _merge(base_table, body)
    merged["description"] = data.get("description", base_table.get("description", ""))
    return merged


def _defaults() -> dict[str, Any]:
    return _resolve(DEFAULT_SCENARIO)


def _merge(base: dict[str, Any], over: Mapping[str, Any], path: str = "") -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in over.items():
        where = f"{path}{key}"
        if path == "" and key not in SCHEMA and key not in DELEGATED and key not in TOP_LEVEL:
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
        if section in TOP_LEVEL:
            continue
        if section in DELEGATED:
            if not isinstance(keys, Mapping):
                raise ScenarioError(f"{section}: expected a table, got {type(keys).__name__}")
            for key in keys:
                if key in DERIVED_KEYS.get(section, {}):
                    raise ScenarioError(f"{section}.{key}: set by {DERIVED_KEYS[section][key]}; "
                                        "expected it absent here")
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
    ctrl = data.get("controller", {})
    if ctrl.get("options") and ctrl.get("type") in ("dsmc", "conventional"):
        raise ScenarioError(f"controller.options: only for a controller.type class ('module:Class'), "
                            f"got controller.type = {ctrl['type']!r}; the built-in controllers take controller.gains")
    fmu = data.get("plant", {}).get("fmu", "")
    if fmu and not Path(fmu).is_file():
        raise ScenarioError(f"plant.fmu: expected an existing .fmu file, got {fmu!r}")


def load(scenario: str | Path | None = None, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Load a scenario: a built-in name, a TOML file, or None (the ``paper`` scenario).

    A file may set any subset of keys; the rest come from its ``base`` (default
    ``paper``). ``overrides`` (from ``--set``) go on top.
    """
    if scenario is None:
        name: str | None = DEFAULT_SCENARIO
    elif isinstance(scenario, str) and scenario in builtin_names():
        name = scenario
    else:
        name = None
    if name is not None:
        data = _resolve(name)
        source = f"built-in scenario {name!r}"
    else:
        p = Path(scenario)
        if not p.is_file():
            raise ScenarioError(f"scenario: expected a built-in scenario name {builtin_names()} or an existing "
                                f"TOML file, got {str(scenario)!r}")
        user = _read_file(p)
        try:
            data = _over_base(user, ())
        except ScenarioError as exc:
            raise ScenarioError(f"scenario {str(p)!r}: {exc}") from exc
        source = str(p)
    if overrides:
        data = _merge(data, overrides)
    validate(data)
    return Scenario(derive_defaults(data), source)


def key_target(key: str) -> tuple[tuple[str, ...], bool]:
    """Where a ``--set``/``--grid`` key goes in the scenario, and whether it names an FMU parameter.

    ``plant.parameters.NAME``, ``controller.gains.NAME`` and ``controller.arm.NAME`` take the rest of the
    key as the name; ``section.key`` of a scenario section is that key
    (``object.length`` included); anything else (``object.m``, ``arm1.c[3]``,
    ``g``, ``solver.h``) is an FMU parameter name, which the plant's model
    description checks.
    """
    parts = key.split(".")
    if len(parts) >= 3 and parts[:2] == ["plant", "parameters"]:
        return ("plant", "parameters", ".".join(parts[2:])), True
    if len(parts) >= 3 and parts[:2] in (["controller", "gains"], ["controller", "arm"]):
        return ("controller", parts[1], ".".join(parts[2:])), False
    if len(parts) == 2 and parts[0] in (*SCHEMA, *DELEGATED):
        if parts[0] != "object" or parts[1] in SCHEMA["object"]:
            return (parts[0], parts[1]), False
    return ("plant", "parameters", key), True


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
    """``["object.length=0.25", "object.m=1.4"]`` -> nested overrides.

    Values are read as TOML values (numbers, booleans, quoted strings); a bare
    word is taken as a string. Keys resolve as :func:`key_target` says, the
    same way ``sweep --grid`` keys do.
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
        target, _ = key_target(key)
        section_schema = SCHEMA.get(target[0], {}) if len(target) == 2 else {}
        if target[-1] in section_schema and section_schema[target[-1]][0] is str:
            value = text.strip().strip('"')  # a string key: --set plant.fmi=3 means "3"
        node = out
        for part in target[:-1]:
            node = node.setdefault(part, {})
        node[target[-1]] = value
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
