"""Reference runs for speed-ups that must keep every result bit for bit.

    python benchmarks/reference.py save BEFORE.npz      # on the commit before the change
    python benchmarks/reference.py save AFTER.npz       # with the change
    python benchmarks/reference.py compare BEFORE.npz AFTER.npz

``save`` builds the FMUs of this checkout into a temporary folder and runs each case of
:data:`CASES` through the fmpy master (``cosim.run``, every output recorded), plus the in-process
loop (``cosim.studies.inprocess.simulate``) of both designs, and stores every recorded column.
``compare`` says, per case, whether every column is bit-identical (NaN equal to NaN) and else the
largest difference and where. It exits 1 when a case differs or is missing.

The results are bit-identical only on the same machine and libraries: numpy's BLAS (the dot
products and the prefilter's 3x3 product) picks its kernel by CPU, so compare files made here.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: name -> keywords of cosim.run; together they go through every path of the master and the FMUs
CASES = {
    "indirect_10ms": dict(step=0.01, stop=100.0),
    "indirect_1ms": dict(step=0.001, stop=20.0),
    "direct_10ms": dict(step=0.01, stop=100.0, set={"gndsc.design": 2}),
    "direct_1ms": dict(step=0.001, stop=20.0, set={"gndsc.design": 2}),
    "no_switching": dict(step=0.01, stop=30.0, set={"gndsc.switching": False}),
    "practical_indirect": dict(step=0.01, stop=60.0, practical=True),
    "practical_direct": dict(step=0.01, stop=60.0, practical=True, set={"gndsc.design": 2}),
    "jacobi": dict(step=0.01, stop=30.0, scheme="jacobi"),
    "gauss_seidel": dict(step=0.01, stop=30.0, scheme="gauss-seidel"),
    "decimation": dict(step=0.005, stop=30.0, fmu_steps={"gndsc": 0.01, "pid": 0.02}),
    "output_interval": dict(step=0.01, stop=30.0, output_interval=0.05),
    "rollback": dict(step=0.02, stop=20.0, rollback_tol=1e-7),
}


def save(path: Path) -> None:
    from cosim import execution
    from cosim.build import build_fmus
    from cosim.studies.inprocess import COLUMNS, simulate
    from fmus.gndsc_controller.gndsc import DIRECT
    from cosim.studies.inprocess import with_params

    arrays = {}
    tmp = Path(tempfile.mkdtemp(prefix="hfv-reference-"))
    try:
        build_fmus(tmp)
        for name, kw in CASES.items():
            res = execution.run(fmu_dir=tmp, build=False, keep=True, **kw)
            arrays[f"{name}|time"] = res.time
            for c in res.columns:
                arrays[f"{name}|{c}"] = res[c]
            print(f"{name}: {len(res.time)} rows, {len(res.columns)} columns", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    for name, params in (("inprocess_indirect", None), ("inprocess_direct", with_params(design=DIRECT))):
        out = simulate(0.01, 100.0, gndsc=params)
        for c in COLUMNS:
            arrays[f"{name}|{c}"] = out[c]
        print(f"{name}: {len(out['time'])} rows", flush=True)
    np.savez_compressed(path, **arrays)
    print(f"saved {len(arrays)} columns to {path}")


def compare(a_path: Path, b_path: Path) -> int:
    a, b = np.load(a_path), np.load(b_path)
    cases = sorted({k.split("|")[0] for k in list(a.files) + list(b.files)})
    failed = 0
    for case in cases:
        keys = sorted({k for k in list(a.files) + list(b.files) if k.split("|")[0] == case})
        worst = None
        for k in keys:
            if k not in a.files or k not in b.files:
                worst = (k, "missing in " + (str(a_path) if k not in a.files else str(b_path)))
                break
            x, y = a[k], b[k]
            if x.shape != y.shape:
                worst = (k, f"shape {x.shape} against {y.shape}")
                break
            if not np.array_equal(x, y, equal_nan=True):
                d = np.abs(x - y)
                i = int(np.nanargmax(d)) if np.isfinite(d).any() else 0
                if worst is None or isinstance(worst[1], str) or d[i] > worst[1]:
                    worst = (k, float(d[i]), i)
        if worst is None:
            print(f"{case}: bit-identical ({len(keys)} columns)")
        else:
            failed += 1
            print(f"{case}: DIFFERS, {worst}")
    return 1 if failed else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("save", help="run the reference cases and store every column")
    s.add_argument("path", type=Path)
    c = sub.add_parser("compare", help="compare two saved files bit for bit")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = ap.parse_args(argv)
    if args.cmd == "save":
        save(args.path)
        return 0
    return compare(args.a, args.b)


if __name__ == "__main__":
    sys.exit(main())
