"""Command line: ``hfv-cosim build|run|export-ssp``.

``hfv-cosim run`` with no arguments runs the paper's nominal scenario (indirect design, 100 s,
+1000 ft altitude and +400 ft/s velocity steps) and prints a short summary.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path


def _cmd_build(args) -> int:
    from cosim.build import build_fmus

    for name, path in build_fmus(args.out).items():
        print(f"{name}: {path}")
    return 0


def _pair(text: str, what: str):
    from cosim.errors import CosimError

    if "=" not in text:
        raise CosimError(f"{what} {text}: expected INSTANCE=VALUE")
    name, value = text.split("=", 1)
    try:
        v = float(value)
    except ValueError:
        raise CosimError(f"{what} {text}: '{value}' is not a number") from None
    return name.strip(), v


def _execution(args):
    from cosim.execution import Execution

    sets = []
    if args.design is not None:
        sets.append(f"gndsc.design={1 if args.design == 'indirect' else 2}")
    if args.no_switching:
        sets.append("gndsc.switching=false")
    sets += args.set or []
    fmu_steps = dict(_pair(x, "--fmu-step") for x in (args.fmu_step or []))
    scheme = getattr(args, "scheme", "dependency")
    order = getattr(args, "order", None)
    return Execution(args.system, fmu_dir=args.fmus, step=args.step, fmu_steps=fmu_steps, scheme=scheme,
                     order=order.split(",") if order else None, start=args.start, stop=args.stop,
                     output_interval=getattr(args, "output_interval", None), set=sets or None,
                     record=getattr(args, "record", None), build="stale",
                     rollback_tol=getattr(args, "rollback_tol", None), min_step=getattr(args, "min_step", None),
                     rollback_strict=getattr(args, "rollback_strict", False),
                     practical=getattr(args, "practical", False))


def _cmd_run(args) -> int:
    from cosim.errors import CosimError
    from cosim.summary import SummaryObserver

    try:
        ex = _execution(args)
    except CosimError as e:
        print(f"hfv-cosim run: error: {e}", file=sys.stderr)
        return 2
    summary = SummaryObserver()
    progress = (not args.quiet) and sys.stderr.isatty()
    design = _design_label(ex)
    print(f"hfv-cosim run: {design}, {ex.start:g} to {ex.stop:g} s, step {ex.h:g} s, scheme {ex.scheme.value}"
          + "".join(f", {n} every {d * ex.h:g} s" for n, d in zip(ex.system.names(), ex.decimations) if d > 1)
          + f" -> {args.out}", file=sys.stderr)
    status = 0
    try:
        res = ex.run(out=args.out, observers=[summary], keep=False, progress=progress)
        wall = res.stats.get("wall_s", math.nan)
        rb = res.stats.get("rollback")
        extra = "" if rb is None else (f"; rollback: {rb['rejected']} rejected of {rb['estimates']} estimates, "
                                      f"smallest step {rb['smallest_step']:g} s")
        print(f"done in {wall:.2f} s wall time ({res.stats['steps']} steps{extra})", file=sys.stderr)
    except CosimError as e:
        print(f"hfv-cosim run: error: {e} (rows up to the failure are in {args.out})", file=sys.stderr)
        status = 1
    except KeyboardInterrupt:
        print(f"hfv-cosim run: interrupted (rows so far are in {args.out})", file=sys.stderr)
        status = 130
    finally:
        ex.close()
    if summary.last is not None:
        for line in summary.lines():
            print(line)
    if status == 0 and args.plots:
        from cosim.plots import plot_csv

        files = plot_csv(args.out, args.plots, title=design)
        print(f"figures: {', '.join(str(f) for f in files)}", file=sys.stderr)
    return status


def _design_label(ex) -> str:
    p = {(b.component, b.variable): b.value for b in ex.system.parameters}
    if ("gndsc", "design") not in p and "gndsc" not in ex.system.names():
        return ex.system.name
    design = {1: "indirect", 2: "direct"}.get(p.get(("gndsc", "design"), 1), str(p.get(("gndsc", "design"))))
    sw = p.get(("gndsc", "switching"), True)
    practical = ", practical variant" if p.get(("gndsc", "variant"), 0) == 1 else ""
    return f"{design} design{'' if sw else ', no switching'}{practical}"


def _cmd_export(args) -> int:
    from cosim.errors import CosimError
    from cosim.structure import export_ssp

    try:
        ex = _execution(args)
        try:
            path = export_ssp(ex.system, args.output, ex.paths, ex.descriptions)
        finally:
            ex.close()
    except CosimError as e:
        print(f"hfv-cosim export-ssp: error: {e}", file=sys.stderr)
        return 2
    print(f"{path}: {len(ex.system.components)} components, {len(ex.system.connections)} connections, "
          f"{len(ex.system.parameters)} parameter values, step {ex.h:g} s, stop {ex.stop:g} s")
    return 0


def _add_system_options(p: argparse.ArgumentParser, scheme: bool = True) -> None:
    g = p.add_argument_group("system and settings")
    g.add_argument("--system", metavar="FILE", help="system description .ssd or .ssp "
                   "(default: the shipped SystemStructure.ssd: plant, gndsc, pid)")
    g.add_argument("--fmus", metavar="DIR", help="folder with the FMU files (default for the shipped system: "
                   "build/fmus, built first when missing or older than fmus/)")
    g.add_argument("--design", choices=("indirect", "direct"), help="GNDSC design: gndsc.design = 1 | 2 "
                   "(default: the system's, indirect)")
    g.add_argument("--no-switching", action="store_true", help="gndsc.switching = false (NN always on)")
    g.add_argument("--practical", action="store_true", help="beyond the paper: gndsc.variant = 1 (practical "
                   "set), pid.limits = true with pid.Phi_max = 1.0, plant.limits = true (--set values still win)")
    g.add_argument("--set", action="append", metavar="INSTANCE.VAR=VALUE",
                   help="start value of a parameter or an unconnected input (repeatable)")
    g.add_argument("--step", type=float, metavar="H", help="base communication step [s] (default 0.01)")
    g.add_argument("--fmu-step", action="append", metavar="INSTANCE=H",
                   help="communication step of one instance [s], a whole multiple of --step (repeatable)")
    if scheme:  # the .ssp carries no scheme: another tool uses its own
        g.add_argument("--scheme", choices=("dependency", "jacobi", "gauss-seidel"), default="dependency",
                       help="dependency-ordered exchange (default), Jacobi, or Gauss-Seidel")
        g.add_argument("--order", metavar="A,B,C", help="Gauss-Seidel order of the instances (default: system order)")
        g.add_argument("--rollback-tol", type=float, metavar="TOL",
                       help="step-doubling error estimate on the connected outputs (scaled by max(nominal, |y|)): "
                       "a step whose estimate exceeds TOL is rolled back (FMU state) and taken as two halves")
        g.add_argument("--min-step", type=float, metavar="H", help="smallest step of --rollback-tol, --step/2^k "
                       "(default --step/16); minimum steps are taken without an estimate")
        g.add_argument("--rollback-strict", action="store_true",
                       help="with --rollback-tol: an estimate above TOL at the minimum step is an error")
    g.add_argument("--start", type=float, metavar="T", help="start time [s] (default 0)")
    g.add_argument("--stop", type=float, metavar="T", help="stop time [s] (default 100)")


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hfv-cosim", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="build HfvPlant.fmu, GndscController.fmu and VelocityPid.fmu")
    b.add_argument("--out", default="build/fmus", help="output folder (default build/fmus)")
    b.set_defaults(func=_cmd_build)

    r = sub.add_parser("run", help="run the co-simulation (default: the paper's nominal scenario)",
                       description="Run the closed loop and print a summary.")
    _add_system_options(r)
    o = r.add_argument_group("output")
    o.add_argument("--out", default="out/run.csv", metavar="FILE.csv", help="CSV written as the run goes "
                   "(default out/run.csv)")
    o.add_argument("--record", action="append", metavar="COLUMNS",
                   help="record only these INSTANCE.VAR columns (comma list, patterns like 'gndsc.m*', or an "
                   "instance name; repeatable; default every output)")
    o.add_argument("--output-interval", type=float, metavar="DT", help="time between rows [s], a whole "
                   "multiple of --step (default: every step)")
    o.add_argument("--plots", metavar="DIR", help="write PNG figures (tracking, states, inputs, switching, "
                   "NN weights, robust terms) into DIR")
    o.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_run)

    e = sub.add_parser("export-ssp", help="write a self-contained .ssp (FMUs, connections, parameter values, "
                       "default experiment) that other FMI tools open")
    e.add_argument("output", metavar="OUT.ssp")
    _add_system_options(e, scheme=False)
    e.set_defaults(func=_cmd_export)

    from cosim.sensitivity import add_subcommand as _add_sensitivity
    _add_sensitivity(sub)

    from cosim.campaign import add_subcommand as _add_campaign
    _add_campaign(sub)
    return p


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
