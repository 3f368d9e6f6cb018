"""Sub-commands of ``tentacle-cosim`` beyond ``build-fmu``: ``run`` and ``plot``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _cmd_run(args: argparse.Namespace) -> int:
    from cosim.interrupt import EXIT_INTERRUPTED, StopRequest
    from cosim.run import run_scenario
    from cosim.scenario import load, parse_set

    if args.scenario and args.scenario.lower().endswith(".ssp"):
        return _run_ssp(args)
    for option, value in (("--ordering", args.ordering), ("--step", args.step), ("--stop", args.stop)):
        if value is not None:
            raise ValueError(f"{option}: only for an SSP file (a scenario sets it with --set simulation....), "
                             f"got a scenario {args.scenario or 'paper'!r}")
    overrides = parse_set(args.set or [])
    if args.arm_model:
        overrides.setdefault("plant", {})["arm_model"] = args.arm_model
    if args.controller:
        overrides.setdefault("controller", {})["type"] = args.controller
    scn = load(args.scenario, overrides)  # every error is raised here, before anything runs
    out = Path(args.out)
    with StopRequest() as stop:
        summary = run_scenario(scn, out, show_progress=not args.quiet, figures=not args.no_figures, stop=stop,
                               figure_worker=getattr(args, "figure_worker", None) or True)
    if summary.get("interrupted"):
        print(f"tentacle-cosim run: interrupted by {summary.get('interrupted_by')}: {summary.get('interruption')}; "
              f"what was recorded is in {out}/ (summary.json: \"interrupted\": true)", file=sys.stderr)
        return EXIT_INTERRUPTED
    return _report(summary, ["rms_error_cycle1_m", "rms_error_cycle2_m", "max_abs_force_N", "max_constraint_drift_m",
                             "reach_time_dsmc_s", "reach_time_conventional_s", "real_time_factor"],
                   f"results in {out}/ (results.csv, summary.json, figures/)")


def _report(summary: dict, keys: list[str], where: str) -> int:
    """Print the ``keys`` of a finished run's summary and ``where`` its files are; the exit status."""
    print(json.dumps({k: summary.get(k) for k in keys if k in summary}, indent=2))
    print(where)
    if not summary.get("completed", False):
        print(f"run did not complete: {summary.get('message')}", file=sys.stderr)
        return 1
    return 0


def _run_ssp(args: argparse.Namespace) -> int:
    from cosim.interrupt import EXIT_INTERRUPTED, StopRequest
    from cosim.ssp_run import run_ssp_file

    for option, value in (("--set", args.set), ("--controller", args.controller), ("--arm-model", args.arm_model)):
        if value:
            raise ValueError(f"{option}: only for a scenario; an SSP run takes --ordering, --step and --stop, "
                             f"got {option} with {args.scenario}")
    out = Path(args.out)
    with StopRequest() as stop:
        summary = run_ssp_file(args.scenario, out, step=args.step, stop=args.stop, ordering=args.ordering,
                               show_progress=not args.quiet, figures=not args.no_figures, stop_request=stop)
    if summary.get("interrupted"):
        print(f"tentacle-cosim run: interrupted; what was recorded is in {out}/", file=sys.stderr)
        return EXIT_INTERRUPTED
    return _report(summary, ["rms_error_cycle1_m", "rms_error_cycle2_m", "max_abs_force_N", "max_constraint_drift_m",
                             "ordering", "step_s", "real_time_factor"],
                   f"results in {out}/ (results.csv, summary.json)")


def _cmd_export_ssp(args: argparse.Namespace) -> int:
    from cosim.scenario import load, parse_set
    from cosim.ssp_export import export_ssp

    scn = load(args.scenario, parse_set(args.set or []))
    name = args.scenario or "paper"
    out = Path(args.output) if args.output else Path(f"{Path(name).stem}.ssp")
    if out.is_dir():
        raise ValueError(f"-o {out}: expected a file path for the SSP, got a directory (e.g. -o {out / 'paper.ssp'})")
    print(export_ssp(scn, out, fmi=args.fmi, force=args.force))
    return 0


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from cosim.scenario import DEFAULT_SCENARIO, describe_builtins

    rows = describe_builtins()
    width = max(len(n) for n, _ in rows)
    for name, text in rows:
        mark = " (default)" if name == DEFAULT_SCENARIO else ""
        print(f"{name:<{width}}  {text}{mark}")
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from cosim.outdir import DirectoryLock, check_run, read_manifest, remove_temporaries, write_manifest
    from cosim.rendering import FigureWorker, render_all

    directory = Path(args.directory)
    if not (directory / "results.csv").is_file():
        raise FileNotFoundError(f"{directory}: expected a directory written by 'tentacle-cosim run' "
                                "(with results.csv), found none")
    manifest = read_manifest(directory)
    if manifest is not None:
        check_run(directory, derived=FIGURES)
    lock = DirectoryLock(directory.absolute())
    lock.acquire(str(directory))
    worker = FigureWorker.start(processes=2)
    try:
        paths = render_all(directory, with_animation=not args.no_animation, worker=worker)
        if manifest is not None:
            write_manifest(directory, manifest.get("run_id", ""))
    except BaseException:
        remove_temporaries(directory)  # render_all ended the worker at once: it may leave a temporary file behind
        raise
    finally:
        if worker is not None:
            worker.close()
        lock.release()
    for p in paths:
        print(p)
    return 0


def _add_ssp_run_options(r: argparse.ArgumentParser) -> None:
    """The options of ``run`` that apply to an SSP file only."""
    r.add_argument("--ordering", choices=["gauss-seidel", "jacobi", "parallel"],
                   help="SSP only: the master's ordering, or 'parallel', the FMI importers' scheme (outputs read "
                        "after each FMU's step); default: the SSP's tentacle-cosim annotation, else parallel")
    r.add_argument("--step", type=_positive("--step"), help="SSP only: communication step (s), default the SSP's")
    r.add_argument("--stop", type=_positive("--stop"), help="SSP only: stop time (s), default the SSP's stopTime")


def _positive(name: str):
    from cosim.cli import positive_float_option

    return positive_float_option(name)


#: What ``plot`` renders into a run directory (may differ from the manifest: plot rewrites them).
FIGURES = ("figures/", "animation.gif")


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``run``, ``plot`` and the commands of the analysis and sweep modules to ``sub``."""
    r = sub.add_parser(
        "run", help="run a scenario (default: the paper scenario)", allow_abbrev=False,
        description="Run a scenario (default: the paper scenario) with its conventional baseline and write "
                    "results.csv, summary.json, scenario.toml, figures and a manifest.json into --out. The run "
                    "is written beside --out and renamed into place when complete; an earlier run there is "
                    "replaced as a whole, a directory holding other files is refused. Ctrl-C (SIGINT) or "
                    "SIGTERM stops within a few communication steps and saves what was recorded.",
        epilog="exit status: 0 completed, 1 the run diverged (what was recorded is saved), 2 bad input (nothing "
               "written), 130 interrupted (what was recorded is saved, \"interrupted\": true).")
    r.add_argument("scenario", nargs="?",
                   help="a built-in scenario name (see 'tentacle-cosim scenarios'), a TOML file (default: paper), "
                        "or an SSP 1.0 archive FILE.ssp (every component an FMU, run by our master)")
    r.add_argument("--out", default="results", help="output directory (default: ./results)")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set plant.parameters.object.m=1.4 (repeatable)")
    r.add_argument("--controller", choices=["dsmc", "conventional"], help="override controller.type")
    r.add_argument("--arm-model", choices=["lightweight", "distributed"], help="override plant.arm_model")
    r.add_argument("--no-figures", action="store_true", help="skip the figures and the animation")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar or status lines")
    r.set_defaults(func=_cmd_run)

    e = sub.add_parser(
        "export-ssp", help="write a scenario's closed loop as an SSP 1.0 archive", allow_abbrev=False,
        description="Write the plant and the controller blocks of a scenario (default: paper) as FMUs in an SSP 1.0 "
                    "archive: SystemStructure.ssd with every connection of the master's wiring, the parameter "
                    "values (resources/*.ssv) and the default experiment (start, stop; step and ordering in a "
                    "tentacle-cosim annotation). 'tentacle-cosim run FILE.ssp' runs it back.",
        epilog="exit status: 0 written, 2 bad input or a build error (nothing written).")
    e.add_argument("scenario", nargs="?", help="a built-in scenario name or a TOML file (default: paper)")
    e.add_argument("-o", "--output", metavar="FILE.ssp", help="the archive (default: ./<scenario>.ssp)")
    e.add_argument("--fmi", choices=["2", "3"], default="2", help="FMI version of the FMUs (default 2)")
    e.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario value (repeatable)")
    e.add_argument("--force", action="store_true", help="rebuild the block FMUs even if cached")
    e.set_defaults(func=_cmd_export_ssp)
    _add_ssp_run_options(r)

    s = sub.add_parser("scenarios", help="list the built-in scenarios", allow_abbrev=False,
                       description="List the built-in scenarios, one line each: the name (for 'run', 'analyze', "
                                   "'sweep' and a file's base = \"NAME\") and what it runs.")
    s.set_defaults(func=_cmd_scenarios)

    p = sub.add_parser(
        "plot", help="render the figures again from a saved run", allow_abbrev=False,
        description="Render the figures (and the animation) of a directory written by 'tentacle-cosim run' "
                    "again from its results. A directory whose files are not those its manifest.json lists "
                    "(files from different runs) is refused.",
        epilog="exit status: 0 rendered, 2 not a run directory or files from different runs, 130 interrupted.")
    p.add_argument("directory", help="a directory written by 'tentacle-cosim run'")
    p.add_argument("--no-animation", action="store_true")
    p.add_argument("-q", "--quiet", action="store_true", help="no status lines")
    p.set_defaults(func=_cmd_plot)

    import importlib.util

    for module in ("cosim.analyze", "cosim.sweep"):
        # Registered by the module that implements the command (analyze, sweep).
        if importlib.util.find_spec(module) is not None:
            importlib.import_module(module).register(sub)
