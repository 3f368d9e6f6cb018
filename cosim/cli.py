"""The ``tentacle-cosim`` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from cosim.progress import show_status, status_logger

if TYPE_CHECKING:
    from cosim.rendering import FigureWorker

_log = status_logger(__name__)


class CliError(ValueError):
    """A command-line value is not acceptable."""


def int_option(name: str, low: int, high: int | None = None):
    """An argparse type: an integer in ``low..high`` (no upper bound when ``high`` is None)."""
    expected = f"{low}..{high}" if high is not None else f"an integer >= {low}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"{name}: expected an integer, got {text!r}") from exc
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"{name}: expected {expected}, got {value}")
        return value

    return parse


def positive_float_option(name: str):
    """An argparse type: a finite number > 0."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"{name}: expected a number, got {text!r}") from exc
        if not (value > 0 and value < float("inf")):
            raise argparse.ArgumentTypeError(f"{name}: expected a finite number > 0, got {text!r}")
        return value

    return parse


def _cmd_build_fmu(args: argparse.Namespace) -> int:
    if args.output and Path(args.output).is_dir():
        raise CliError(f"-o {args.output}: expected a file path for the FMU, got a directory "
                       f"(e.g. -o {Path(args.output) / 'plant.fmu'})")
    if args.block:
        return _build_block_fmu(args)
    if args.scenario is not None:
        raise CliError(f"SCENARIO ({args.scenario}): expected only with --block (the plant FMU is built from "
                       "--arm-model, --arms, --segments)")
    from fmu_plant.build import build_fmu
    from fmu_plant.cache import check_writable
    from fmu_plant.model import ModelSpec

    check_writable()
    spec = ModelSpec(n_arms=args.arms, n_segments=args.segments, arm_model=args.arm_model)
    _log.info("building FMI %s plant: %d x %d %s ...", args.fmi, spec.n_arms, spec.n_segments, spec.arm_model)
    built = build_fmu(spec, args.fmi, Path(args.output) if args.output else None, force=args.force)
    state = "from cache" if built.cached else f"built in {built.build_seconds:.1f} s"
    print(f"{built.path} ({state})")
    return 0


def _build_block_fmu(args: argparse.Namespace) -> int:
    """``build-fmu --block KIND [SCENARIO]``: one controller block of the scenario as a Co-Simulation FMU."""
    import time

    from cosim.scenario import load
    from fmu_plant.block_fmu import build_block_fmu
    from fmu_plant.cache import check_writable, copy_out

    check_writable()
    scn = load(args.scenario)
    _log.info("building FMI %s %s block FMU of %s ...", args.fmi, args.block, args.scenario or "paper")
    started = time.perf_counter()
    path = build_block_fmu(args.block, scn, int(args.fmi), force=args.force)
    if args.output:
        path = copy_out(path, Path(args.output))
    print(f"{path} ({time.perf_counter() - started:.1f} s)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tentacle-cosim",
        description="Robust control of cooperative tentacle robots by FMI co-simulation.",
        allow_abbrev=False,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    b = sub.add_parser(
        "build-fmu", help="build the plant FMU (cached by content)", allow_abbrev=False,
        description="Build the tentacle-plus-object plant as an FMU (Co-Simulation and Model Exchange) in the "
                    "build cache ($TENTACLE_COSIM_CACHE) and print its path; -o copies it to FILE. A corrupt "
                    "cache entry is reported and rebuilt.",
        epilog="exit status: 0 built or taken from the cache, 2 a bad option or a build error, "
               "130 interrupted (SIGINT/SIGTERM).")
    b.add_argument("--fmi", choices=["2", "3"], default="2", help="FMI version (default 2)")
    b.add_argument("--arm-model", choices=["lightweight", "distributed"], default="lightweight",
                   help="arm model: the paper's approximate model (10) or the distributed-mass model (1)")
    b.add_argument("--arms", type=int_option("--arms", 1, 4), default=2, help="number of arms, 1..4")
    b.add_argument("--segments", type=int_option("--segments", 1, 50), default=7,
                   help="elements per arm, 1..50")
    b.add_argument("-o", "--output", metavar="FILE", help="copy the FMU to this file path")
    b.add_argument("--force", action="store_true", help="rebuild even if cached")
    b.add_argument("-q", "--quiet", action="store_true", help="no status lines")
    b.add_argument("--block", choices=["trajectory", "force", "controller", "load"],
                   help="build this controller block of SCENARIO as a Co-Simulation FMU instead of the plant "
                        "(its signals, its configuration as parameters, its state in the FMU state)")
    b.add_argument("scenario", nargs="?", metavar="SCENARIO",
                   help="with --block: a built-in scenario name or a TOML file (default paper)")
    b.set_defaults(func=_cmd_build_fmu)

    _add_later_commands(sub)
    return parser


def _add_later_commands(sub: argparse._SubParsersAction) -> None:
    """Hook for the commands defined in other modules (run, plot, analyze, sweep)."""
    from cosim import commands

    commands.register(sub)


def _early_figure_worker(argv: Sequence[str]) -> FigureWorker | None:
    """The figure workers of a ``run`` that draws figures, started before the parser is built; else None.

    Building the parser imports most of the toolchain (0.2-0.3 s): started first,
    the workers' fork server imports matplotlib meanwhile, and is ready when the
    main run is saved (started after it, it was not yet, measured). The words of
    ``argv`` only suggest such a run (the parser decides): a worker started for a
    command that does not use it is closed, and a run not recognized here starts
    its worker later, as any caller of :func:`cosim.run.run_scenario` does.
    """
    words = list(argv)
    if (not words or words[0] != "run" or any(w in ("-h", "--help", "--no-figures") for w in words)
            or any(w.lower().endswith(".ssp") for w in words)):
        return None
    from cosim.rendering import FigureWorker

    return FigureWorker.start(processes=2)


def main(argv: Sequence[str] | None = None) -> int:
    from cosim.interrupt import EXIT_INTERRUPTED, terminate_as_interrupt

    terminate_as_interrupt()  # SIGTERM, like SIGINT, ends with one line and status 130
    command = "COMMAND"
    argv = sys.argv[1:] if argv is None else list(argv)
    worker = None
    try:
        worker = _early_figure_worker(argv)
        parser = build_parser()
        args = parser.parse_args(argv)
        args.figure_worker = worker  # the command that uses it closes it
        command = args.command
        show_status(not getattr(args, "quiet", False))  # status lines on a terminal, unless --quiet
        return int(args.func(args) or 0)
    except KeyboardInterrupt as exc:
        signame = getattr(exc, "signame", "SIGINT")
        detail = getattr(exc, "message", "") or "stopped"
        print(f"\ntentacle-cosim {command}: interrupted by {signame}: {detail}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (ValueError, TypeError, RuntimeError, OSError) as exc:
        print(f"tentacle-cosim {command}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        if worker is not None:
            worker.close(wait=False)  # nothing when the command closed it


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
