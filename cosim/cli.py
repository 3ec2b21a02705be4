"""hfv-cosim: FMI 2.0 / 3.0 co-simulation of the global neural DSC of a hypersonic flight vehicle.

Every command is listed below with its purpose; ``hfv-cosim COMMAND --help`` gives its options.

``hfv-cosim run`` with no arguments runs the paper's nominal scenario (indirect design, 100 s,
+1000 ft altitude and +400 ft/s velocity steps) and prints a short summary.
"""
from __future__ import annotations

import argparse
import math
import os
import sys

# Before numpy loads: one OpenBLAS thread. Every product here is of a few hundred values or fewer,
# which OpenBLAS computes on one thread anyway; its idle second thread still cost ~0.1 s of CPU per
# process (11 % of a 20 s run), and the results are the same bit for bit. A value set by the user wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from cosim.studies.scenario import DESIGNS  # noqa: E402


def _cmd_build(args) -> int:
    from cosim.build import build_fmus

    for name, path in build_fmus(args.out, fmi_version=args.fmi_version).items():
        print(f"{name}: {path}")
    return 0


def _pair(text: str, what: str):
    from cosim.errors import CosimError
    from cosim.settings import split_assignment

    name, value = split_assignment(text, what)
    try:
        v = float(value)
    except ValueError:
        raise CosimError(f"{what} {text}: '{value}' is not a number") from None
    return name, v


def _settings(args):
    """The RunSettings of the parsed options (run and export-ssp)."""
    from cosim.settings import RunSettings

    sets = []
    if args.design is not None:
        sets.append(f"gndsc.design={DESIGNS[args.design]}")
    if args.no_switching:
        sets.append("gndsc.switching=false")
    sets += args.set or []
    order = getattr(args, "order", None)
    return RunSettings.from_keywords(
        step=args.step, fmu_steps=dict(_pair(x, "--fmu-step") for x in (args.fmu_step or [])),
        scheme=getattr(args, "scheme", "dependency"), order=order.split(",") if order else None,
        start=args.start, stop=args.stop, output_interval=getattr(args, "output_interval", None),
        start_values=sets, record=getattr(args, "record", None), rollback_tol=getattr(args, "rollback_tol", None),
        min_step=getattr(args, "min_step", None), rollback_strict=getattr(args, "rollback_strict", False),
        practical=getattr(args, "practical", False))


def _execution(args):
    from cosim.execution import Execution

    return Execution(args.system, _settings(args), fmu_dir=args.fmus, build="stale", fmi_version=args.fmi_version)


def _cmd_run(args) -> int:
    from cosim.errors import CosimError
    from cosim.studies.summary import SummaryObserver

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
    try:
        res = ex.run(out=args.out, observers=[summary], keep=False, progress=progress)
    except CosimError as e:  # the error is the last line: no summary of the rows before it
        print(f"hfv-cosim run: error: {e} (rows up to the failure are in {args.out})", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"hfv-cosim run: interrupted (rows so far are in {args.out})", file=sys.stderr)
        return 130
    finally:
        ex.close()
    wall = res.stats.get("wall_s", math.nan)
    rb = res.stats.get("rollback")
    extra = "" if rb is None else (f"; rollback: {rb['rejected']} rejected of {rb['estimates']} estimates, "
                                  f"smallest step {rb['smallest_step']:g} s")
    print(f"done in {wall:.2f} s wall time ({res.stats['steps']} steps{extra})", file=sys.stderr)
    if summary.last is not None:
        for line in summary.lines():
            print(line)
    if args.plots:
        from cosim.studies.plots import plot_csv

        files = plot_csv(args.out, args.plots, title=design)
        print(f"figures: {', '.join(str(f) for f in files)}", file=sys.stderr)
    return 0


def _design_label(ex) -> str:
    p = {(b.component, b.variable): b.value for b in ex.system.parameters}
    if ("gndsc", "design") not in p and "gndsc" not in ex.system.names():
        return ex.system.name
    code = p.get(("gndsc", "design"), DESIGNS["indirect"])
    design = {v: k for k, v in DESIGNS.items()}.get(code, str(code))
    sw = p.get(("gndsc", "switching"), True)
    practical = ", practical variant" if p.get(("gndsc", "variant"), 0) == 1 else ""
    return f"{design} design{'' if sw else ', no switching'}{practical}"


def _cmd_describe(args) -> int:
    from pathlib import Path

    from cosim.describe import csv_text, markdown
    from cosim.errors import CosimError

    try:
        if args.fmu:
            files = [Path(f) for f in args.fmu]
        else:
            from cosim.build import FMU_SOURCES, ensure_default_fmus

            if args.fmus is None:
                d = ensure_default_fmus(args.fmi_version)
            else:
                from cosim.build import check_fmu_dir
                from cosim.structure import load_system

                d = Path(args.fmus)
                check_fmu_dir(load_system(None)[0], d)
            files = [d / f"{name}.fmu" for name in FMU_SOURCES]
        print((csv_text if args.format == "csv" else markdown)(files), end="")
    except CosimError as e:
        print(f"hfv-cosim describe: error: {e}", file=sys.stderr)
        return 2
    return 0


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
    g.add_argument("--fmi-version", type=int, choices=(2, 3), help="the FMUs' standard: 3 takes the shipped "
                   "system's FMUs from build/fmus3 (FMI 3.0, built first when missing or stale); with --fmus, "
                   "an FMU of the other standard is refused (default: build/fmus, either standard accepted)")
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
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    b = sub.add_parser("build", help="build HfvPlant.fmu, GndscController.fmu and VelocityPid.fmu",
                       description="Build the three FMUs with pythonfmu (FMI 2.0) or pythonfmu3 (FMI 3.0) from the same "
                       "sources; each carries documentation/index.html "
                       "(what it is, its variables, the equations it implements).")
    b.add_argument("--fmi-version", type=int, choices=(2, 3), default=2,
                   help="2: FMI 2.0 with pythonfmu (default); 3: FMI 3.0 with pythonfmu3")
    b.add_argument("--out", help="output folder (default build/fmus; build/fmus3 with --fmi-version 3)")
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

    e = sub.add_parser("export-ssp", help="write a self-contained .ssp that other FMI tools open")
    e.add_argument("output", metavar="OUT.ssp")
    _add_system_options(e, scheme=False)
    e.set_defaults(func=_cmd_export)

    d = sub.add_parser("describe", help="print the FMUs' variable tables from their modelDescription",
                       description="Print each FMU's variables from its modelDescription.xml, as Markdown or CSV.")
    d.add_argument("fmu", nargs="*", metavar="FMU", help="FMU files (default: the three FMUs of this project, "
                   "built into build/fmus first when missing or stale)")
    d.add_argument("--fmus", metavar="DIR", help="folder of the project's FMUs (instead of build/fmus)")
    d.add_argument("--fmi-version", type=int, choices=(2, 3), default=2,
                   help="3: the FMI 3.0 set in build/fmus3 (default 2: build/fmus)")
    d.add_argument("--format", choices=("markdown", "csv"), default="markdown", help="output format (default markdown)")
    d.set_defaults(func=_cmd_describe)

    from cosim.studies.sensitivity import add_subcommand as _add_sensitivity
    _add_sensitivity(sub)

    from cosim.studies.campaign import add_subcommand as _add_campaign
    _add_campaign(sub)

    from cosim.doctor import add_subcommand as _add_doctor
    _add_doctor(sub)
    return p


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
