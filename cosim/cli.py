"""Command line: ``hfv-cosim build|run|export-ssp|sensitivity|campaign``."""
from __future__ import annotations

import argparse
import sys


def _cmd_build(args) -> int:
    from cosim.build import build_fmus

    for name, path in build_fmus(args.out).items():
        print(f"{name}: {path}")
    return 0


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hfv-cosim", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="build HfvPlant.fmu, GndscController.fmu and VelocityPid.fmu")
    b.add_argument("--out", default="build/fmus", help="output folder (default build/fmus)")
    b.set_defaults(func=_cmd_build)
    return p


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
