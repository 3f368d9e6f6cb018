"""The one table of FMU variables, rendered into modelDescription.xml and C.

Value references are the positions in this table, so the XML and the C lookup
table (``model_data.h``) are two renderings of the same list and cannot drift.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fmu_plant.model import PlantModel

# Kinds of variable, mirrored by the C enum in c/core_common.h.
STATE, DERIVATIVE, INPUT, OUTPUT, PARAMETER = "state", "derivative", "input", "output", "parameter"
KIND_CODES = {STATE: 0, DERIVATIVE: 1, INPUT: 2, OUTPUT: 3, PARAMETER: 4}
VARIABILITY_CODES = {"continuous": 0, "tunable": 1, "fixed": 2}


@dataclass(frozen=True)
class Variable:
    """One FMU variable.

    ``index`` points into the C array of its kind (``x``, ``xdot``, ``u``,
    ``y`` or ``p``); ``derivative_of`` names the state whose derivative it is.
    """

    name: str
    vr: int
    kind: str
    index: int
    causality: str
    variability: str
    initial: str | None
    start: float | None
    unit: str
    description: str
    derivative_of: str | None = None
    min: float | None = None
    max: float | None = None


_STATE_UNITS = {"q": "rad", "dq": "rad/s", "x": "m", "z": "m", "phi": "rad",
                "dx": "m/s", "dz": "m/s", "dphi": "rad/s"}
_OUTPUT_UNITS = {"tip.x": "m", "tip.z": "m", "F.x": "N", "F.z": "N",
                 "energy": "J", "constraint.residual": "m"}


def _state_unit(name: str) -> str:
    leaf = name.split(".")[-1].split("[")[0]
    return _STATE_UNITS[leaf]


def _output_unit(name: str) -> str:
    for suffix, unit in _OUTPUT_UNITS.items():
        if name.endswith(suffix):
            return unit
    raise KeyError(name)


def _acc_unit(unit: str) -> str:
    return {"rad/s": "rad/s2", "m/s": "m/s2"}[unit]


def variable_table(model: PlantModel) -> list[Variable]:
    """Build the ordered variable list of ``model`` (value reference = position)."""
    spec = model.spec
    states = model.state_names()
    table: list[Variable] = []

    def add(**kw: object) -> None:
        table.append(Variable(vr=len(table), **kw))  # type: ignore[arg-type]

    descriptions = {
        "q": "absolute angle of element", "dq": "angular rate of element",
        "x": "object centre x", "z": "object centre z", "phi": "object orientation",
        "dx": "object centre velocity x", "dz": "object centre velocity z",
        "dphi": "object angular rate",
    }
    for i, name in enumerate(states):
        leaf = name.split(".")[-1].split("[")[0]
        add(name=name, kind=STATE, index=i, causality="output", variability="continuous",
            initial="calculated", start=None, unit=_state_unit(name),
            description=descriptions[leaf],
            derivative_of=states[i - spec.n_pos] if i >= spec.n_pos else None)
    for i, name in enumerate(states[spec.n_pos :]):
        add(name=f"der({name})", kind=DERIVATIVE, index=spec.n_pos + i, causality="local",
            variability="continuous", initial="calculated", start=None,
            unit=_acc_unit(_state_unit(name)), description=f"derivative of {name}",
            derivative_of=name)
    for i, name in enumerate(model.input_names()):
        add(name=name, kind=INPUT, index=i, causality="input", variability="continuous",
            initial=None, start=0.0, unit="N.m", description="torque on element")
    for i, name in enumerate(model.output_names):
        desc = {
            "energy": "total mechanical energy (kinetic + potential)",
            "constraint.residual": "largest tip-object constraint violation",
        }.get(name, "tip position" if ".tip." in name else "force of the arm on the object")
        add(name=name, kind=OUTPUT, index=i, causality="output", variability="continuous",
            initial="calculated", start=None, unit=_output_unit(name), description=desc)
    for i, prm in enumerate(model.params):
        add(name=prm.name, kind=PARAMETER, index=i, causality="parameter",
            variability=prm.variability, initial="exact", start=prm.start, unit=prm.unit,
            description=prm.description, min=prm.min, max=prm.max)
    return table


def render_var_table(table: list[Variable], source: str,
                     variability_codes: dict[str, int] = VARIABILITY_CODES) -> list[str]:
    """The C lines of ``MODEL_VARS`` and ``MODEL_VAR_NAMES`` for ``table`` (``source``: the file it comes from).

    One renderer for the plant's and the blocks' ``model_data.c``, so that the value
    references of the C table are those of the model description.
    """
    c = [f"/* Generated from the variable table of {source}: do not edit. */",
         '#include "core.h"', "", "const VarInfo MODEL_VARS[MODEL_NVARS] = {"]
    for v in table:
        c.append(f"    {{{KIND_CODES[v.kind]}, {variability_codes[v.variability]}, {v.index}}}, /* {v.vr}: {v.name} */")
    c.append("};")
    c.append("const char *const MODEL_VAR_NAMES[MODEL_NVARS] = {")
    c += [f'    "{v.name}",' for v in table]
    c.append("};")
    return c


def xml_attributes(v: Variable, derivative_ref: str | None) -> tuple[list[str], list[str]]:
    """XML attributes of ``v``: (the variable's own, its type's).

    FMI 2.0 puts the second list on the ``<Real>`` child, FMI 3.0 on the
    ``<Float64>`` element itself. ``derivative_ref`` is how the version refers
    to the state whose derivative ``v`` is (1-based index or value reference).
    """
    from xml.sax.saxutils import quoteattr

    own = [f"name={quoteattr(v.name)}", f'valueReference="{v.vr}"', f"description={quoteattr(v.description)}",
           f'causality="{v.causality}"', f'variability="{v.variability}"']
    if v.initial and v.causality != "input":
        own.append(f'initial="{v.initial}"')
    typed = [f'unit="{v.unit}"']
    for attr, value in (("start", v.start), ("min", v.min), ("max", v.max)):
        if value is not None:
            typed.append(f'{attr}="{float(value)!r}"')
    if derivative_ref is not None:
        typed.append(f'derivative="{derivative_ref}"')
    return own, typed


def dependencies(model: PlantModel, table: list[Variable]) -> dict[str, list[int]]:
    """Structural dependencies (1-based variable indices) of outputs and derivatives.

    Read from the sparsity of the CasADi Jacobian ``d(x', y) / d(x, u)``, so they
    are exact rather than conservative.
    """
    spec = model.spec
    sp = model.jacobian_sparsity
    nx = spec.n_x
    by_kind = {(v.kind, v.index): v.vr + 1 for v in table if v.kind in (STATE, INPUT)}
    known = [by_kind[(STATE, i)] for i in range(nx)] + [by_kind[(INPUT, i)] for i in range(spec.n_q)]
    dense = _sparsity_matrix(sp)
    deps: dict[str, list[int]] = {}
    for v in table:
        if v.kind == STATE:
            deps[v.name] = [v.vr + 1]  # a state output depends on itself only
            continue
        if v.kind == DERIVATIVE:
            row = v.index
        elif v.kind == OUTPUT:
            row = nx + v.index
        else:
            continue
        deps[v.name] = sorted(known[c] for c in np.flatnonzero(dense[row]))
    return deps


def _sparsity_matrix(sp: object) -> np.ndarray:
    rows, cols = sp.get_triplet()  # type: ignore[attr-defined]
    mat = np.zeros(sp.shape, dtype=bool)  # type: ignore[attr-defined]
    mat[rows, cols] = True
    return mat
