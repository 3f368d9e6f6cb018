"""Your own controller in our loop: a block class named in the scenario.

A controller is a :class:`controllers.block.Block`: a class with ``name``,
named ``inputs`` and ``outputs`` (FMI structured names such as ``arm1.q[5]``),
``units`` and ``step(t, u) -> y``. The master wires every input to the output of
the same name of another block, so a controller reads what it names: the
plant's ``arm{j}.q[i]``, ``arm{j}.dq[i]``, ``arm{j}.F.x/z``, ``object.*``; the
trajectory's ``arm{j}.q_d[i]``, ``arm{j}.dq_d[i]``, ``arm{j}.ddq_d[i]``,
``object.x_d`` ...; the force distribution's ``arm{j}.F_d.x/z``. It must drive
the plant's inputs ``arm{j}.T[i]`` (N m).

In a scenario::

    [controller]
    type = "my_controller.py:MyController"     # a file beside the scenario, or
    # type = "mypackage.module:MyController"   # an importable module

    [controller.options]                       # keyword arguments of the class
    kp = 5.0

The class is constructed as ``MyController(context, **options)`` with a
:class:`ControllerContext` (the arms' structure, the step, the nominal model);
an option the class does not take is an error naming it.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.block import Block

__all__ = ["BUILT_IN", "ControllerContext", "UserBlockError", "is_user_type", "load_controller_class",
           "make_controller"]

#: The controllers the toolchain ships.
BUILT_IN = ("dsmc", "conventional")
_SPEC = re.compile(r"^(?P<module>[^:]+):(?P<cls>[A-Za-z_][A-Za-z0-9_]*)$")


class UserBlockError(ValueError):
    """A user controller cannot be loaded or built (names the scenario key)."""


@dataclass(frozen=True)
class ControllerContext:
    """What a controller may need to know about the loop it runs in.

    Attributes
    ----------
    n_arms, n_segments : int
        The arms' structure.
    delta : float
        Element length (m).
    step : float
        Communication step (s); ``step`` is called every ``step * controller_every`` s.
    m, c : numpy.ndarray
        The nominal diagonal inertia (kg m^2) and damping (N m s/rad) of model (10),
        ``(n_arms, n_segments)`` (``[controller.gains]`` m and c).
    bases : numpy.ndarray
        Base positions ``(n_arms, 2)`` (m).
    """

    n_arms: int
    n_segments: int
    delta: float
    step: float
    m: np.ndarray
    c: np.ndarray
    bases: np.ndarray


def is_user_type(kind: str) -> bool:
    """True when ``controller.type`` names a class (``module:Class``) rather than a built-in controller."""
    return kind not in BUILT_IN and _SPEC.match(kind) is not None


def load_controller_class(spec: str, relative_to: Path | None = None) -> type[Block]:
    """Import the class of ``controller.type = "module:Class"`` or ``"file.py:Class"``.

    A ``.py`` path is taken relative to ``relative_to`` (the scenario file's
    directory) when it is not absolute.
    """
    match = _SPEC.match(spec)
    if match is None:
        raise UserBlockError(f"controller.type: expected {' or '.join(map(repr, BUILT_IN))} or 'module:Class', "
                             f"got {spec!r}")
    module_name, cls_name = match["module"], match["cls"]
    if module_name.endswith(".py"):
        path = Path(module_name)
        if not path.is_absolute() and relative_to is not None:
            path = relative_to / path
        if not path.is_file():
            raise UserBlockError(f"controller.type: expected an existing Python file, got {str(path)!r}")
        unique = f"tentacle_user_{abs(hash(str(path.resolve())))}"
        loader_spec = importlib.util.spec_from_file_location(unique, path)
        if loader_spec is None or loader_spec.loader is None:
            raise UserBlockError(f"controller.type: cannot import {str(path)!r}")
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[unique] = module
        try:
            loader_spec.loader.exec_module(module)
        except Exception as exc:  # the user's module failed: report it as the scenario's error
            raise UserBlockError(f"controller.type: importing {str(path)!r} failed: "
                                 f"{type(exc).__name__}: {exc}") from exc
    else:
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise UserBlockError(f"controller.type: expected an importable module, got {module_name!r} ({exc})") \
                from exc
    cls = getattr(module, cls_name, None)
    if not (inspect.isclass(cls) and issubclass(cls, Block)):
        raise UserBlockError(f"controller.type: expected {cls_name!r} in {module_name!r} to be a subclass of "
                             f"controllers.block.Block, got {type(cls).__name__ if cls is not None else 'nothing'}")
    return cls


def make_controller(spec: str, options: dict[str, Any], context: ControllerContext,
                    relative_to: Path | None = None) -> Block:
    """Build the user's controller ``cls(context, **options)`` and check its interface."""
    cls = load_controller_class(spec, relative_to)
    try:
        inspect.signature(cls).bind(context, **options)
    except TypeError as exc:
        raise UserBlockError(f"controller.options: {cls.__name__} does not take these options: {exc}") from exc
    try:
        block = cls(context, **options)
    except (ValueError, TypeError) as exc:
        raise UserBlockError(f"controller.options: {cls.__name__}: {exc}") from exc
    needed = [f"arm{j}.T[{i}]" for j in range(1, context.n_arms + 1) for i in range(1, context.n_segments + 1)]
    missing = [name for name in needed if name not in block.outputs]
    if missing:
        raise UserBlockError(f"controller.type: expected {cls.__name__} to output the plant's torques, "
                             f"missing {missing[:3]}{' ...' if len(missing) > 3 else ''}")
    return block
