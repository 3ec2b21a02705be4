"""How reproducible the nominal runs are, and why "within 1e-12 of the scipy-based FMUs" cannot be
asked of the indirect design.

The FMUs need numpy only, so the prefilter's zero-order-hold exponential is the project's own
(`fmus.common.prefilter.expm`, long-double Taylor series, no BLAS) instead of `scipy.linalg.expm`.
These tests measure three facts the README states:

1. scipy's exponential is not one function of its input: for some prefilters and steps its bits
   depend on the OpenBLAS kernel the CPU selects (forced here with OPENBLAS_CORETYPE); the project's
   exponential does not. The NN's dot products go through OpenBLAS too, so no run is bit-for-bit the
   same on every CPU.
2. The direct design (no chatter) with the project's exponential is within 1e-12 of the same run
   with scipy's, on the same kernel.
3. The indirect design's paper-law run is chaotic at the ulp level: the scipy-based run itself moves
   by far more than 1e-12 when only the BLAS kernel changes, by as much as the switch to the project's
   exponential moves it. No exponential but scipy's own on the same CPU kernel reproduces it to 1e-12.

Each kernel runs in its own process (OpenBLAS reads OPENBLAS_CORETYPE when it loads).
"""
from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import textwrap
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def _cpu_flags() -> set:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


# Haswell needs AVX2 and FMA; Prescott (SSE3) runs on every x86-64 CPU of the last 20 years.
KERNELS = ("Haswell", "Prescott")
pytestmark = pytest.mark.skipif(
    platform.machine() not in ("x86_64", "AMD64") or not {"avx2", "fma"} <= _cpu_flags(),
    reason="forcing OpenBLAS kernels needs an x86-64 CPU with AVX2 and FMA")

_RUN = """
import dataclasses, json, sys
import numpy as np
import scipy.linalg
from fmus.common import prefilter
from cosim.studies.inprocess import simulate
from fmus.gndsc_controller.gndsc import GndscParams, DIRECT, INDIRECT

out = {"discrete": {}, "runs": {}}
own = prefilter.expm
for name, f in (("own", own), ("scipy", scipy.linalg.expm)):
    prefilter.expm = f
    prefilter.discrete.cache_clear()
    out["discrete"][name] = [np.concatenate([a.ravel() for a in prefilter.discrete(*w, h)]).tobytes().hex()
                             for w in ((0.5, 0.2, 0.7), (0.3, 0.2, 0.7), (1.0, 0.5, 0.9), (2.0, 1.0, 0.7))
                             for h in (0.001, 0.01, 0.02)]
    for design in (INDIRECT, DIRECT):
        r = simulate(H=0.01, stop=float(sys.argv[1]), gndsc=dataclasses.replace(GndscParams(), design=design))
        out["runs"][f"{name}-{design}"] = {c: r[c].tolist() for c in ("h", "V", "delta_e")}
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def kernels():
    """{kernel: output of _RUN} for each forced OpenBLAS kernel, 100 s nominal runs at 10 ms."""
    def one(kernel):
        env = dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_CORETYPE=kernel, OPENBLAS_VERBOSE="2")
        r = subprocess.run([sys.executable, "-c", textwrap.dedent(_RUN), "100"], capture_output=True,
                           text=True, env=env, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        return json.loads(r.stdout.splitlines()[-1])
    with ThreadPoolExecutor(2) as pool:
        return dict(zip(KERNELS, pool.map(one, KERNELS)))


def _rel(a, b, col):
    a, b = np.asarray(a[col]), np.asarray(b[col])
    assert a.shape == b.shape
    return float(np.max(np.abs(a - b)) / np.max(np.abs(a)))


def test_scipy_expm_depends_on_the_blas_kernel_the_projects_does_not(kernels):
    a, b = (kernels[k]["discrete"] for k in KERNELS)
    assert a["own"] == b["own"], "the FMUs' exponential must not depend on the BLAS kernel"
    assert a["scipy"] != b["scipy"], "scipy.linalg.expm gave the same bits under both kernels"
    # and the two agree to rounding: the project's is not a different discretization
    for own, sci in zip(a["own"], a["scipy"]):
        A, S = (np.frombuffer(bytes.fromhex(x), dtype=float) for x in (own, sci))
        assert np.allclose(A, S, rtol=4e-16, atol=1e-17)


def test_direct_design_within_1e12_of_the_scipy_based_run(kernels):
    for k in KERNELS:
        runs = kernels[k]["runs"]
        for col in ("h", "V", "delta_e"):
            assert _rel(runs["scipy-2"], runs["own-2"], col) <= 1e-12, (k, col)


def test_indirect_run_is_not_reproducible_to_1e12_even_by_scipy(kernels):
    """The scipy-based indirect run under two BLAS kernels differs in delta_e by more than 1 %
    of its peak; the project's exponential moves it by the same order (not more than 10x that),
    and its h, V stay close (chaos in the chattering robust terms, not a different law)."""
    own, scipy_a, scipy_b = (kernels[KERNELS[0]]["runs"]["own-1"], kernels[KERNELS[0]]["runs"]["scipy-1"],
                             kernels[KERNELS[1]]["runs"]["scipy-1"])
    across = _rel(scipy_a, scipy_b, "delta_e")
    assert across > 1e-2, f"scipy's indirect run moved by only {across:.1e} across BLAS kernels"
    assert _rel(scipy_a, own, "delta_e") <= 10 * across
    for col in ("h", "V"):
        assert _rel(scipy_a, own, col) <= 1e-5, col
