"""README claims that had no test, each tested as stated (or the README text corrected).

Maths claims use the in-process loop ``cosim.studies.inprocess.simulate`` (the source maths, bit-identical to
the FMU run: test_shipped_fmus.py); FMU behaviour claims use the built FMUs; CLI claims invoke the CLI.
Numbers quoted in the README are rounded to 3 figures; where the quantity is a peak of the indirect
design's chatter (a sign-like robust term driving two differentiating filters, so rounding-level
differences move it), the tolerance is 1 % rather than the last digit.
"""
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from cosim.studies.inprocess import simulate, with_params
from fmus.hfv_plant.model import trim

ROOT = Path(__file__).resolve().parents[2]
DEG = 180.0 / math.pi
FMI2_DISCARD = 2


def _slave(path, name="x"):
    md = read_model_description(str(path))
    d = extract(str(path))
    f = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=name)
    f.instantiate()
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    return f, {v.name: v.valueReference for v in md.modelVariables}, d


# ---- "What follows from the laws as printed" -------------------------------------------------

def test_first_pitch_command_is_zero_and_elevator_23_7_deg(fmu_dir):
    """README: x2c(0) = (-k1 x1~ + gammadot_d)/g1_hat = 0 (weights 0, x1~ = 0, gammadot_d = 0 at the
    start, m1 = 1: exactly 0), not the trim pitch 0.065 rad; initial elevator command 23.7 deg (trim
    16.4 deg). Read from the controller FMU in initialization mode with its start-value inputs (the
    paper's initial state); 0.05 deg is the rounding of the quoted figure."""
    f, vr, d = _slave(fmu_dir / "GndscController.fmu", "gndsc")
    try:
        x2c, de, m1 = f.getReal([vr["x2c"], vr["delta_e"], vr["m1"]])
        f.exitInitializationMode()
        assert f.getReal([vr["x2c"]])[0] == x2c
    finally:
        f.terminate()
        f.freeInstance()
        shutil.rmtree(d, ignore_errors=True)
    assert x2c == 0.0 and m1 == 1.0
    assert abs(de * DEG - 23.7) < 0.05, de * DEG
    alpha_t, de_t, _ = trim(7850.0, 86000.0)
    assert abs(alpha_t - 0.065) < 5e-4 and abs(de_t * DEG - 16.4) < 0.05


@pytest.fixture(scope="module")
def indirect_10ms():
    return simulate(H=0.01, stop=100.0, gndsc=with_params(design=1))


def test_indirect_peak_elevator_10ms_and_tracking(indirect_10ms):
    """README: "measured peak 529 deg at H = 10 ms ... although tracking holds (final altitude error
    below 0.01 ft)"; the peak falls while m1 < 1 (m1 back at 1 at ~20 s). Measured 529.16 deg at
    3.51 s, final e_h -2.9e-5 ft, peak after 30 s 16.2 deg (the trim region)."""
    r = indirect_10ms
    t, de = r["time"], np.abs(r["delta_e"]) * DEG
    assert abs(de.max() - 529.0) < 0.01 * 529.0
    t_last_off = t[np.nonzero(r["m1"] < 0.999)[0][-1]]
    assert t[np.argmax(de)] < t_last_off
    assert de[t >= 30.0].max() < 20.0
    assert abs(r["h"][-1] - r["h_r"][-1]) < 0.01


def test_indirect_peak_elevator_2ms():
    """README: peak 264 deg at H = 2 ms (measured 264.50 deg at 3.52 s; 25 s cover it and the
    chatter window, m1 < 1 until ~20 s)."""
    r = simulate(H=0.002, stop=25.0, gndsc=with_params(design=1))
    assert abs(np.max(np.abs(r["delta_e"])) * DEG - 264.0) < 0.01 * 264.0


def test_direct_peak_elevator_27_deg():
    """README: "its peak elevator is 27 deg"; docs/results.md: 12.4 .. 26.8 deg (measured 12.41 ..
    26.77 deg over 100 s; no chatter, so 0.05 deg is the rounding of the quoted figures)."""
    r = simulate(H=0.01, stop=100.0, gndsc=with_params(design=2))
    de = r["delta_e"] * DEG
    assert abs(de.max() - 26.8) < 0.05 and abs(de.min() - 12.4) < 0.05


@pytest.mark.parametrize("prefactor, peak", [(True, 783.0), (False, 33.0)])
def test_rbf_prefactor_burst(prefactor, peak):
    """README, interpretation 3: without switching at H = 2 ms, peak elevator 783 deg with the (13)
    prefactor against 33 deg without. Measured over 100 s: 782.66 deg at 13.7 s / 33.16 deg at 15.0 s,
    so 20 s cover both; tolerance 1 % (chatter peak, see module docstring)."""
    r = simulate(H=0.002, stop=20.0, gndsc=with_params(design=1, switching=False, rbf_prefactor=prefactor))
    assert len(r["time"]) == 10001
    assert abs(np.max(np.abs(r["delta_e"])) * DEG - peak) < 0.01 * peak


# ---- FMU behaviour ----------------------------------------------------------------------------

def test_controller_refuses_a_step_whose_result_would_be_non_finite(fmu_dir):
    """README: "A step whose result would be non-finite is refused the same way and leaves the FMU as
    it was." Finite inputs (h 500 ft above the reference) and a finite but enormous step (1e306 s):
    the integral of the altitude error overflows. The step returns fmi2Discard, the outputs are
    unchanged, and the next normal step gives exactly what an instance that never saw the bad step
    gives."""
    def fresh(name):
        f, vr, d = _slave(fmu_dir / "GndscController.fmu", name)
        f.exitInitializationMode()
        f.setReal([vr["h"]], [86500.0])
        return f, vr, d

    a, vr, da = fresh("a")
    b, _, db = fresh("b")
    outs = [v for k, v in vr.items() if k in ("delta_e", "h_r", "e_h", "x2c", "x2d", "x3d", "norm_w1", "norm_w3")]
    try:
        before = a.getReal(outs)
        with pytest.raises(FMICallException) as err:
            a.doStep(0.0, 1e306)
        assert err.value.status == FMI2_DISCARD
        assert a.getReal(outs) == before
        for f in (a, b):
            f.doStep(0.0, 0.01)
        assert a.getReal(outs) == b.getReal(outs)
        assert a.getReal(outs) != before
    finally:
        for f in (a, b):
            f.terminate()
            f.freeInstance()
        shutil.rmtree(da, ignore_errors=True)
        shutil.rmtree(db, ignore_errors=True)


def test_run_rebuilds_an_fmu_older_than_the_sources(fmu_dir, tmp_path):
    """README: `run` builds the FMUs first "when the FMUs are missing or older than fmus/ (it says
    so on stderr)". Only the FMU made older than the sources is rebuilt; a fresh one is left alone."""
    from cosim.execution import ensure_fmus
    from cosim.structure import read_ssd

    d = tmp_path / "fmus"
    shutil.copytree(fmu_dir, d)
    os.utime(d / "VelocityPid.fmu", (1.0, 1.0))  # 1970: older than every source file
    fresh = {n: (d / n).stat().st_mtime_ns for n in ("HfvPlant.fmu", "GndscController.fmu")}
    msgs = []
    system = read_ssd(ROOT / "cosim" / "data" / "SystemStructure.ssd")
    ensure_fmus(system, d, check_stale=True, log=msgs.append)
    assert len(msgs) == 1 and "VelocityPid" in msgs[0] and "older than fmus/" in msgs[0], msgs
    assert "HfvPlant" not in msgs[0] and "GndscController" not in msgs[0]
    assert (d / "VelocityPid.fmu").stat().st_mtime > 1e9
    assert {n: (d / n).stat().st_mtime_ns for n in fresh} == fresh
    msgs.clear()
    ensure_fmus(system, d, check_stale=True, log=msgs.append)  # now up to date: nothing to do
    assert msgs == []


# ---- the CLI commands -------------------------------------------------------------------------

def _cli(tmp_path, *argv, timeout=300):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "cosim.cli", *map(str, argv)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_hfv_cosim_build(tmp_path):
    """`hfv-cosim build --out DIR` writes the three FMUs, each a valid FMI 2.0 co-simulation FMU
    (fmpy.validation) with its model identifier."""
    from fmpy.validation import validate_fmu
    p = _cli(tmp_path, "build", "--out", tmp_path / "out")
    assert p.returncode == 0, p.stderr
    for name in ("HfvPlant", "GndscController", "VelocityPid"):
        path = tmp_path / "out" / f"{name}.fmu"
        assert path.is_file() and name in p.stdout + p.stderr
        assert validate_fmu(str(path)) == []
        assert read_model_description(str(path)).coSimulation.modelIdentifier == name


def test_hfv_cosim_sensitivity_short(fmu_dir, tmp_path):
    """`hfv-cosim sensitivity` on a short ladder (direct design, communication steps 5/10/20 ms, 2 s):
    exit 0, the CSV and the plot written, the finest run its own reference (error 0) and the
    coarser runs' h errors growing with the step (first order: the README's p = 0.9-1.1)."""
    import csv
    out = tmp_path / "sens"
    p = _cli(tmp_path, "sensitivity", "--design", "direct", "--only", "communication", "--steps",
             "0.005,0.01,0.02", "--stop", "2", "--jobs", "1", "--fmus", fmu_dir, "--out", out, "--quiet")
    assert p.returncode == 0, p.stderr[-2000:]
    files = sorted(x.name for x in out.iterdir())
    assert any(f.endswith(".csv") for f in files) and any(f.endswith(".png") for f in files), files
    rows = list(csv.DictReader(open(next(out.glob("*.csv")))))
    assert len(rows) >= 3, rows
    hkey = next(k for k in rows[0] if k.startswith("h") and "max" in k)
    errs = [float(r[hkey]) for r in rows[:3]]
    assert errs[0] == 0.0 and 0.0 < errs[1] < errs[2], (hkey, errs)


# ---- the global claim with switching off ----------------------------------------------------------

@pytest.mark.parametrize("design", ["indirect", "direct"])
@pytest.mark.parametrize("name", ["gamma +3", "theta -3", "q +5"])
def test_conventional_design_holds_on_the_same_set(fmu_dir, name, design):
    """docs/results.md: "The conventional design (switching off) holds on the same set". 25 s through
    the FMUs: bounded, windows re-entered (measured t_re 14.95-23.03 s indirect, 12.0-12.9 s direct;
    the bound 24 s is the end of the run less one second: the indirect gamma +3 case re-enters late)
    and |e_h(25 s)| below 10 ft (measured 2.2-5.6 ft; 1.8x)."""
    from cosim.studies.global_claim import case, run_case
    r = run_case(case(name), design, "no switching", stop=25.0, fmu_dir=fmu_dir)["row"]
    assert r["bounded"], r["failure"]
    assert r["t_re"] < 24.0
    assert abs(r["e_h"]) < 10.0


# ---- the scheme-study table ---------------------------------------------------------------------

# README, "Schemes, and why the default is dependency order" (40 s, python -m cosim.studies.scheme_study):
# (design, H, metric) -> {scheme: value}
SCHEME_TABLE = {
    (2, 0.01, "tv_last_10s"): {"dependency": 0.0024, "gauss-seidel": 0.14, "jacobi": 0.14},
    (2, 0.01, "eh_end"): {"dependency": -0.24, "gauss-seidel": -1.02, "jacobi": -1.01},
    (1, 0.01, "de_peak_after_10s"): {"dependency": 0.96, "gauss-seidel": 4.0, "jacobi": 27.0},
    (1, 0.02, "eh_peak_after_20s"): {"dependency": 1.4, "gauss-seidel": 14.0, "jacobi": 13.0},
}


@pytest.mark.slow
def test_scheme_study_table(fmu_dir):
    """Every cell of the README's scheme table from ``cosim.studies.scheme_study.study`` (40 s, H = 10 and
    20 ms, both designs, the three schemes; ~20 s). The README gives 2 figures, so 5 % (rounding of
    "0.14" is up to 4 %); measured e.g. 0.00235 / 0.139 / 0.142, -0.238 / -1.020 / -1.009 ft,
    0.962 / 4.04 / 27.1 rad, 1.36 / 14.1 / 13.0 ft."""
    from cosim.studies.scheme_study import study
    got = {(r["design"], r["h"], r["scheme"]): r for r in study(40.0, str(fmu_dir), steps=(0.01, 0.02))}
    assert all(r["ok"] for r in got.values())
    for (design, h, metric), cells in SCHEME_TABLE.items():
        for scheme, quoted in cells.items():
            value = got[(design, h, scheme)][metric]
            assert abs(value - quoted) <= 0.05 * abs(quoted), (design, h, metric, scheme, value, quoted)


def test_rbf_prefactor_scales_basis_and_adaptation_gain():
    """README, interpretation 3: with widths of one grid spacing (21 nodes over [-1, 1], spacing 0.1)
    the prefactor 1/(sqrt(2 pi) sigma) makes the basis ~4x larger (analytic: 1/(sqrt(2 pi) 0.1) =
    3.989) and the effective step-1 adaptation gain Gamma_f sum(theta^2) ~16x larger (analytic ratio
    1/(2 pi 0.1^2) = 15.92): 56 instead of 3.5 1/s^2 at its largest over the window (measured 56.42 and
    3.545; the quoted figures' rounding, 0.5 and 0.05)."""
    from fmus.gndsc_controller.gndsc import GndscParams
    from fmus.gndsc_controller.rbf import RbfGrid
    p = GndscParams()
    xs = np.linspace(-1.0, 1.0, 2001)
    plain, scaled = RbfGrid([p.ind_N1], p.rbf_width, False), RbfGrid([p.ind_N1], p.rbf_width, True)
    k = 1.0 / (math.sqrt(2 * math.pi) * 0.1)
    for x in (-0.37, 0.0, 0.5):
        np.testing.assert_allclose(scaled([x]), k * plain([x]), rtol=1e-13)
    g_plain = max(p.ind_Gamma_f * float(np.sum(plain([x]) ** 2)) for x in xs)
    g_scaled = max(p.ind_Gamma_f * float(np.sum(scaled([x]) ** 2)) for x in xs)
    assert abs(g_plain - 3.5) < 0.05 and abs(g_scaled - 56.0) < 0.5
    assert g_scaled / g_plain == pytest.approx(k ** 2, rel=1e-12)


@pytest.mark.parametrize("design, lo, hi", [(1, (0.0015, 0.006), (1.0, 4.0)), (2, (3.5e-5, 1.5e-4), (1e-3, 4e-3))])
def test_rollback_estimate_in_the_first_second(fmu_dir, design, lo, hi):
    """README, Rollback: the step-doubling estimate per 10 ms step over the first second is 0.003-2.1
    (indirect; measured 0.00288-2.15, median 0.016) and 7e-5-0.002 (direct; measured 7.2e-5-1.93e-3).
    A huge tolerance (no step rejected) gives the plain run's estimates; bounds about 2x either way."""
    import cosim
    r = cosim.run(step=0.01, stop=1.0, rollback_tol=1e9, fmu_dir=str(fmu_dir), set={"gndsc.design": design})
    rb = r.stats["rollback"]
    b = rb["base_estimates"]
    assert rb["rejected"] == 0 and len(b) == 100
    assert lo[0] < b.min() < lo[1] and hi[0] < b.max() < hi[1], (b.min(), b.max())


# ---- docs/results.md claims of the global-claim study --------------------------------------------

def test_climb_leaves_the_x1_window(indirect_10ms):
    """README/results: "The climb needs a flight-path angle of about 0.0105 rad, outside the x1 window
    [-0.008, 0.008], so m1 drops to 0 during the climb". Measured max gamma 0.01065 rad; m1 = 0 at
    4.06 s. Tolerance 0.0005 rad (the quoted "about")."""
    r = indirect_10ms
    assert abs(np.max(r["gamma"]) - 0.0105) < 5e-4 and np.max(r["gamma"]) > 0.008
    assert np.min(r["m1"]) == 0.0 and r["time"][np.argmin(r["m1"])] < 15.0


@pytest.mark.parametrize("design, name, holds", [("indirect", "nominal (paper)", False), ("indirect", "q -3", False),
                                                 ("direct", "nominal (paper)", True), ("direct", "q -3", True),
                                                 ("direct", "gamma +3", False)])
def test_actuator_limits(fmu_dir, design, name, holds):
    """docs/results.md: with the plant's limits on (|delta_e| <= 30 deg) and switching on, every
    indirect case tumbles, the nominal one included, and every direct case except nominal and q -3
    tumbles. Measured: |alpha| passes 90 deg at 7.5 s (indirect nominal), 6.5 s (direct gamma +3),
    4.5 s (direct q +3); the direct nominal and q -3 runs hold (t_re 12.1 s, e_h(60 s) 0.019 ft).
    10 s runs for the tumbles (about 1.3x the latest measured), 25 s for the holding cases."""
    from cosim.studies.global_claim import case, run_case
    r = run_case(case(name), design, "switching + limits", stop=25.0 if holds else 10.0, fmu_dir=fmu_dir)["row"]
    if holds:
        assert r["bounded"] and r["t_re"] < 14.0 and abs(r["e_h"]) < 10.0, r
    else:
        assert not r["bounded"] and r["peak_alpha_deg"] > 90.0, r


def _x0(name):
    from cosim.studies.global_claim import case
    c = case(name)
    return (7850.0, 86000.0, c.theta0 - c.gamma0, c.gamma0, c.q0)


@pytest.mark.parametrize("design, t_div", [(1, 0.39), (2, 0.94)])
def test_negative_fpa_divergence_is_not_a_sampling_artefact(design, t_div):
    """docs/results.md: gamma -3 diverges at H = 2 ms too (in-process, 0.39 s and 0.94 s): the run
    stops (non-finite plant state) at the quoted time +-0.02 s (rounding of the quote plus a sample)."""
    r = simulate(H=0.002, stop=5.0, gndsc=with_params(design=design), x0=_x0("gamma -3"))
    assert abs(r["time"][-1] - t_div) < 0.02


@pytest.mark.parametrize("design, settings, name, diverges", [
    (1, dict(ind_k1=0.5), "gamma -5", True), (2, dict(dir_k1=10.0), "gamma -5", True),
    (1, dict(fU_margin=3.0), "gamma -3", True), (2, dict(fU_margin=3.0), "gamma -3", True),
    (1, dict(fU_margin=0.0), "gamma -3", True), (2, dict(fU_margin=0.0), "gamma -3", True),
    (1, dict(fU_margin=3.0), "gamma -2", True), (2, dict(fU_margin=3.0), "gamma -2", False)])
def test_fU_margin_and_k1_cases(design, settings, name, diverges):
    """docs/results.md: "gamma -5 still diverges in-process with those [smaller k1] gains"; f_iU cannot
    make gamma -3 hold (fU_margin = 3 or 0 diverges); fU_margin = 3 "also breaks gamma -2 for the
    indirect design in-process" (the direct design holds it). Measured: the diverging runs stop before
    1.3 s (0.35-1.21 s); the direct gamma -2 run completes 30 s with |alpha| <= 18.4 deg."""
    r = simulate(H=0.01, stop=5.0 if diverges else 30.0, gndsc=with_params(design=design, **settings), x0=_x0(name))
    if diverges:
        assert r["time"][-1] < 2.0
    else:
        assert r["time"][-1] == 30.0 and np.degrees(np.max(np.abs(r["alpha"]))) < 25.0


def test_first_pitch_command_figures_of_the_divergence_analysis():
    """docs/results.md, "Why gamma0 <= -0.024 rad diverges", item 1, at gamma0 = -0.024 rad (indirect,
    m1 = 0): x2c(0) ~ 1.03 rad, of which f1U/g1 adds 0.14 rad (measured 1.0302 and 0.1338: the
    quotes' rounding, 0.005 and 0.01); g1_hat ~ 0.067 1/s (from x2c without f1U: (k1 |x1t| +
    gammadot_d)/x2c = 0.0670); direct: x2c = -k1 x1t = 0.48 rad exactly (k1 = 20)."""
    from cosim.studies.global_claim import case
    from fmus.gndsc_controller.gndsc import Gndsc, GndscParams, Measurement
    c = case("gamma -3")
    y = Measurement(7850.0, 86000.0, c.gamma0, c.theta0, 0.0, 87000.0)

    def ev(**kw):
        g = Gndsc(GndscParams(**kw))
        return g.evaluate(g.start(y), y)

    full, bare = ev(), ev(fU_margin=0.0)
    assert full.m1 == 0.0
    assert abs(full.x2c - 1.03) < 0.005 and abs((full.x2c - bare.x2c) - 0.14) < 0.01
    g1 = (2.0 * 0.024 + bare.gammadot_d) / bare.x2c
    assert abs(g1 - 0.067) < 0.0005
    assert ev(design=2).x2c == pytest.approx(0.48, rel=1e-12)


def test_plant_facts_of_the_divergence_analysis():
    """docs/results.md, item 2: the short-period pole sqrt(qbar S cbar (CM_a + 2 CM_a2 alpha)/Iyy) is
    1.8 1/s at trim and 3.2 1/s at alpha = 0.55 rad (measured 1.838, 3.221 at V = 7850 ft/s, h = 86000
    ft); statically stable (CM_a + 2 CM_a2 alpha < 0) below alpha = -CM_a/(2 CM_a2) = -0.17 rad; the
    thrust fit turns negative above alpha = 0.22 rad at the trim Phi and 0.36 rad at Phi = 1 (measured
    0.2197, 0.3609)."""
    from scipy.optimize import brentq
    from fmus.hfv_plant.model import PlantParams, forces
    p = PlantParams()
    alpha_t, de_t, phi_t = trim(7850.0, 86000.0)
    qbar = forces(7850.0, 86000.0, alpha_t, de_t, phi_t)[-1]
    pole = lambda a: math.sqrt(qbar * p.S * p.cbar * (p.CM_a + 2 * p.CM_a2 * a) / p.Iyy)
    assert abs(pole(alpha_t) - 1.8) < 0.05 and abs(pole(0.55) - 3.2) < 0.05
    assert abs(-p.CM_a / (2 * p.CM_a2) - (-0.17)) < 0.005
    T = lambda a, Phi: forces(7850.0, 86000.0, a, de_t, Phi)[0]
    assert abs(brentq(lambda a: T(a, phi_t), 0.1, 1.0) - 0.22) < 0.005
    assert abs(brentq(lambda a: T(a, 1.0), 0.1, 1.0) - 0.36) < 0.005


@pytest.mark.parametrize("design", [1, 2])
def test_first_samples_of_m3_and_the_new_trim(design):
    """docs/results.md, section 1: m3(0) = 0.9998 at the very first sample (q0 = 0 inside its
    window); the direct design's m3 is 0 from the first step to 0.82 s and from 0.93 s to 12.25 s
    (exactly 0: the state is outside the window), the indirect one's drops below 0.01 within the first
    second; the new trim is alpha, delta_e, Phi = 0.06170 rad, 0.2791 rad, 0.1601 (tolerances: the
    quoted digits)."""
    r = simulate(H=0.01, stop=13.0, gndsc=with_params(design=design))
    t, m3 = r["time"], r["m3"]
    assert abs(m3[0] - 0.9998) < 5e-5
    if design == 2:
        assert np.all(m3[(t > 0.005) & (t < 0.825)] == 0.0) and np.all(m3[(t > 0.925) & (t < 12.245)] == 0.0)
        assert 0.9 < np.max(m3[(t > 0.825) & (t < 0.925)]) < 0.95 and m3[t > 12.255][0] > 0.0
    else:
        assert np.min(m3[t <= 1.0]) < 0.01
    alpha, de, phi = trim(8250.0, 87000.0)
    assert abs(alpha - 0.06170) < 5e-6 and abs(de - 0.2791) < 5e-5 and abs(phi - 0.1601) < 5e-5


# ---- the step-size sensitivity tables -------------------------------------------------------------

# README, "Step-size sensitivity": rows H = 10 ms of the communication-step tables against H = 1 ms
# (max over 0-100 s on the 0.1 s grid): h [ft], V [ft/s], gamma [rad], delta_e [deg], max |h - h_r| [ft]
SENS_10MS = {1: (0.527, 0.0507, 0.000111, 263.0, 9.32), 2: (0.762, 0.0105, 8.12e-05, 0.522, 19.9)}


@pytest.mark.slow
@pytest.mark.parametrize("design", [1, 2], ids=["indirect", "direct"])
def test_sensitivity_table_rows(design):
    """The README's H = 10 ms rows of both communication-step tables, and the 50 ms row (indirect:
    "failed (plant step refused at t = 4.25 s)"; direct: h max 3.81 ft), recomputed on the in-process
    loop (the same bits as the master, test_shipped_fmus.py); ~10 s per design for the 1 ms reference.
    Tolerance 1 % (3 quoted figures; the indirect delta_e error is chatter, measured 263.5 deg)."""
    ref = simulate(H=0.001, stop=100.0, gndsc=with_params(design=design))
    r = simulate(H=0.01, stop=100.0, gndsc=with_params(design=design))
    got = (np.max(np.abs(r["h"][::10] - ref["h"][::100])), np.max(np.abs(r["V"][::10] - ref["V"][::100])),
           np.max(np.abs(r["gamma"][::10] - ref["gamma"][::100])),
           np.degrees(np.max(np.abs(r["delta_e"][::10] - ref["delta_e"][::100]))),
           np.max(np.abs(r["h"] - r["h_r"])))
    for g, quoted in zip(got, SENS_10MS[design]):
        assert abs(g - quoted) <= 0.01 * quoted, (got, SENS_10MS[design])
    r50 = simulate(H=0.05, stop=100.0, gndsc=with_params(design=design))
    if design == 1:
        assert abs(r50["time"][-1] - 4.25) < 1e-9
    else:
        assert len(r50["time"]) == 2001
        assert abs(np.max(np.abs(r50["h"][::2] - ref["h"][::100])) - 3.81) < 0.01 * 3.81


def test_dsc_filter_chain_gain():
    """docs/results.md: the two DSC filters turn x2c into delta_e with a gain 1/(alpha2 alpha3 g3)
    ~ 270, g3 = qbar S cbar |CM_de| / Iyy at the initial flight condition (1.478 1/s^2: 270.6)."""
    from fmus.gndsc_controller.gndsc import GndscParams
    from fmus.hfv_plant.model import PlantParams, forces
    p, c = PlantParams(), GndscParams()
    alpha_t, de_t, phi_t = trim(7850.0, 86000.0)
    qbar = forces(7850.0, 86000.0, alpha_t, de_t, phi_t)[-1]
    g3 = qbar * p.S * p.cbar * abs(p.CM_de) / p.Iyy
    assert abs(1.0 / (c.alpha2 * c.alpha3 * g3) - 270.0) < 5.0


def test_cli_run_rebuilds_stale_default_fmus(fmu_dir, tmp_path):
    """The same through `hfv-cosim run` with the shipped system: the default folder build/fmus (under
    the working directory) holds an FMU older than fmus/; run rebuilds it, says so on stderr, and
    runs; a second run finds nothing to rebuild."""
    d = tmp_path / "build" / "fmus"
    shutil.copytree(fmu_dir, d)
    os.utime(d / "HfvPlant.fmu", (1.0, 1.0))
    p = _cli(tmp_path, "run", "--stop", "0.1", "--out", tmp_path / "r.csv", "--quiet")
    assert p.returncode == 0, p.stderr[-2000:]
    assert "building HfvPlant into" in p.stderr and "older than fmus/" in p.stderr, p.stderr
    assert (d / "HfvPlant.fmu").stat().st_mtime > 1e9
    p = _cli(tmp_path, "run", "--stop", "0.1", "--out", tmp_path / "r.csv", "--quiet")
    assert p.returncode == 0 and "building" not in p.stderr, p.stderr


def test_an_output_that_would_be_non_finite_never_leaves_the_controller(fmu_dir):
    """README, "Bad input": no non-finite value leaves an FMU as an output. A finite but enormous gain
    (ind_k3 = 1e308 1/s, inside its declared range) and then a pitch rate of 50 rad/s make (36)
    overflow: getReal returns the last finite delta_e (without the check it returned inf) and the
    next doStep returns fmi2Discard; with the pitch rate back, the FMU steps again."""
    import math

    f, vr, d = _slave(fmu_dir / "GndscController.fmu", "nf")
    try:
        f.setReal([vr["ind_k3"]], [1e308])
        f.exitInitializationMode()
        f.doStep(0.0, 0.01)
        before = f.getReal([vr["delta_e"]])
        assert math.isfinite(before[0])
        f.setReal([vr["q"]], [50.0])
        assert f.getReal([vr["delta_e"]]) == before
        with pytest.raises(FMICallException) as err:
            f.doStep(0.01, 0.01)
        assert err.value.status == FMI2_DISCARD
        f.setReal([vr["q"]], [0.0])
        f.doStep(0.01, 0.01)
        assert all(math.isfinite(x) for x in f.getReal([vr["delta_e"], vr["x3c"], vr["x2c"]]))
    finally:
        f.terminate()
        f.freeInstance()
        shutil.rmtree(d, ignore_errors=True)
