"""Sub-commands of ``tentacle-cosim`` beyond ``build-fmu``: ``run`` and ``plot``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _cmd_run(args: argparse.Namespace) -> int:
    from cosim.run import run_scenario
    from cosim.scenario import load, parse_set

    overrides = parse_set(args.set or [])
    if args.arm_model:
        overrides.setdefault("plant", {})["arm_model"] = args.arm_model
    if args.controller:
        overrides.setdefault("controller", {})["type"] = args.controller
    scn = load(args.scenario, overrides)  # every error is raised here, before anything runs
    out = Path(args.out)
    summary = run_scenario(scn, out, show_progress=not args.quiet, figures=not args.no_figures)
    keys = ["rms_error_cycle1_m", "rms_error_cycle2_m", "max_abs_force_N", "max_constraint_drift_m",
            "reach_time_dsmc_s", "reach_time_conventional_s", "real_time_factor"]
    shown = {k: summary.get(k) for k in keys if k in summary}
    print(json.dumps(shown, indent=2))
    print(f"results in {out}/ (results.csv, summary.json, figures/)")
    if not summary.get("completed", False):
        print(f"run did not complete: {summary.get('message')}", file=sys.stderr)
        return 1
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
    from cosim.figures import render_all

    paths = render_all(Path(args.directory), with_animation=not args.no_animation)
    for p in paths:
        print(p)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``run``, ``plot`` and the commands of the analysis and sweep modules to ``sub``."""
    r = sub.add_parser("run", help="run a scenario (default: the paper scenario)", allow_abbrev=False)
    r.add_argument("scenario", nargs="?",
                   help="a built-in scenario name (see 'tentacle-cosim scenarios') or a TOML file (default: paper)")
    r.add_argument("--out", default="results", help="output directory (default: ./results)")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set plant.parameters.object.m=1.4 (repeatable)")
    r.add_argument("--controller", choices=["dsmc", "conventional"], help="override controller.type")
    r.add_argument("--arm-model", choices=["lightweight", "distributed"], help="override plant.arm_model")
    r.add_argument("--no-figures", action="store_true", help="skip the figures and the animation")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_run)

    s = sub.add_parser("scenarios", help="list the built-in scenarios", allow_abbrev=False,
                       description="List the built-in scenarios, one line each: the name (for 'run', 'analyze', "
                                   "'sweep' and a file's base = \"NAME\") and what it runs.")
    s.set_defaults(func=_cmd_scenarios)

    p = sub.add_parser("plot", help="render the figures again from a saved run", allow_abbrev=False)
    p.add_argument("directory", help="a directory written by 'tentacle-cosim run'")
    p.add_argument("--no-animation", action="store_true")
    p.set_defaults(func=_cmd_plot)

    import importlib.util

    for module in ("cosim.analyze", "cosim.sweep"):
        # Registered by the module that implements the command (analyze, sweep).
        if importlib.util.find_spec(module) is not None:
            importlib.import_module(module).register(sub)
