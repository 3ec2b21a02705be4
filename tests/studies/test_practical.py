"""Practical variant of the GNDSC (beyond the paper): the laws, the switches, the targets.

The targets are asserted on a short subset through the FMUs and the master, with the
paper's laws run in the same test on the same case with the plant's actuator limits on.
"""
import dataclasses
import math

import numpy as np
import pytest

from fmus.gndsc_controller.gndsc import DIRECT, INDIRECT, PRACTICAL, Gndsc, GndscParams, Measurement

DE_MAX = 0.5236
Y0 = Measurement(7850.0, 86000.0, 0.0, math.radians(3.5), 0.0, 87000.0)


def _params(design, **kw):
    return dataclasses.replace(GndscParams(), design=design, **kw)


# ---- the laws ---------------------------------------------------------------------------------
@pytest.mark.parametrize("design", [INDIRECT, DIRECT])
def test_every_option_off_by_default_and_paper_path_used(design):
    assert not Gndsc(_params(design)).practical
    assert Gndsc(_params(design, variant=1)).practical


@pytest.mark.parametrize("design", [INDIRECT, DIRECT])
@pytest.mark.parametrize("y", [Y0, Measurement(7900.0, 86100.0, -0.03, 0.03, -0.3, 87000.0),
                               Measurement(7800.0, 85900.0, 0.02, 0.12, 0.2, 87000.0)])
def test_practical_code_with_options_off_equals_paper_laws(design, y):
    """The practical evaluation with every option off gives the paper's laws exactly."""
    c = Gndsc(_params(design))
    s = c.start(Y0)
    s[c.W:] = np.linspace(-0.01, 0.02, len(s) - c.W)  # non-zero weights
    a, b = c.evaluate(s, y), c._evaluate_practical(s, y)
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        assert np.array_equal(va, vb), f.name


def test_boundary_layer_is_linear_gain_inside_the_layer():
    """u_ir = f_iU tanh(x~_i / (f_iU tau)) -> x~_i / tau for small x~_i (indirect steps 1 and 3);
    the paper's tanh(x~ f_iU / w_i) is much steeper there (w3 = 1e-3: nearly a sign function)."""
    tau = 0.5
    c = Gndsc(_params(INDIRECT, bl_tau=tau))
    c0 = Gndsc(_params(INDIRECT))
    s = c.start(Y0)
    y = dataclasses.replace(Y0, gamma=1e-5)
    s[c.X3D] = y.q - 1e-4  # x3t = 1e-4 rad/s
    ev, ev0 = c.evaluate(s, y), c0.evaluate(s, y)
    assert ev.u1r == pytest.approx(ev.x1t / tau, rel=1e-4)  # tanh(z) = z (1 - z^2/3 + ...)
    assert ev.u3r == pytest.approx(ev.x3t / tau, rel=1e-4)
    assert abs(ev0.u1r) > 5 * abs(ev.u1r)
    assert abs(ev0.u3r) > 100 * abs(ev.u3r)


@pytest.mark.parametrize("design", [INDIRECT, DIRECT])
def test_limits_and_anti_windup(design):
    """Far from trim: |gamma_d| < cap, x2c in the band, |x3c| <= cap, delta_e clipped; while the
    elevator is clipped the integral of (7), the NN weights and Wg / vartheta hold."""
    o = dict(gamma_d_max=0.02, x2c_band_lo=-0.05, x2c_band_hi=0.05, x3c_max=0.1, de_limits=True)
    c = Gndsc(_params(design, **o))
    s = c.start(Y0)
    y = Measurement(7850.0, 84000.0, -0.05, 0.0, 0.4, 87000.0)  # 1000+ ft low, pitching up hard
    s[c.IH] = -5000.0
    ev = c.evaluate(s, y)
    assert abs(ev.gamma_d) < 0.02
    assert y.gamma - 0.05 <= ev.x2c <= y.gamma + 0.05
    assert abs(ev.x3c) <= 0.1
    assert -DE_MAX <= ev.delta_e <= DE_MAX and abs(ev.delta_e) == DE_MAX
    assert ev.freeze_adapt and ev.freeze_int
    n = c.advance(s, ev, y, 0.01)
    assert n[c.IH] == s[c.IH]
    assert np.array_equal(n[c.WG1:], s[c.WG1:])  # Wg, vartheta and every NN weight held
    assert not np.array_equal(n[c.X2D:c.X3D + 1], s[c.X2D:c.X3D + 1])  # the DSC filters move


def test_variant_takes_the_practical_set():
    for d in (INDIRECT, DIRECT):
        r = _params(d, variant=1, bl_tau=123.0).resolved()
        for k, v in PRACTICAL[d].items():
            assert getattr(r, k) == v
    assert _params(INDIRECT, bl_tau=0.3).resolved().bl_tau == 0.3  # variant 0: options as given


def test_bad_options_named():
    msgs = " ".join(_params(INDIRECT, variant=2, bl_tau=-1.0, x2c_band_lo=0.1, x2c_band_hi=0.0,
                            de_min=0.2, de_max=0.1).problems())
    for name in ("variant", "bl_tau", "x2c_band_lo", "de_min"):
        assert name in msgs


# ---- the physical bound ------------------------------------------------------------------------
def test_physical_bounds_match_the_issue_feasibility_numbers():
    """Issue 15: largest trimmable alpha at full elevator 0.153 rad at trim Phi, 0.10 rad at
    Phi = 1.5; nose-up q0 above about 0.19-0.20 rad/s unrecoverable (at trim Phi)."""
    from cosim.studies.practical_study import TRIM_PHI, max_trim_alpha, pitch_rate_bound
    from fmus.hfv_plant.model import trim

    assert trim()[2] == pytest.approx(TRIM_PHI, abs=1e-3)
    assert max_trim_alpha(TRIM_PHI) == pytest.approx(0.153, abs=0.005)
    assert max_trim_alpha(1.5) == pytest.approx(0.10, abs=0.005)
    assert 0.16 <= pitch_rate_bound(TRIM_PHI) <= 0.21
    assert pitch_rate_bound(1.5) < pitch_rate_bound(1.0) < pitch_rate_bound(TRIM_PHI)


# ---- the switches ------------------------------------------------------------------------------
def test_practical_switch_sets_the_start_values(fmu_dir):
    from cosim.execution import Execution
    from cosim.studies.scenario import PRACTICAL_SETTINGS
    from cosim.studies.global_claim import PRACTICAL_CONFIGS

    ex = Execution(None, fmu_dir=fmu_dir, stop=1.0, practical=True, set={"pid.Phi_max": 0.9}, build=False)
    try:
        p = {(b.component, b.variable): b.value for b in ex.system.parameters}
    finally:
        ex.close()
    assert p[("gndsc", "variant")] == 1 and p[("plant", "limits")] in (True, "true", 1)
    assert p[("pid", "limits")] in (True, "true", 1)
    assert float(p[("pid", "Phi_max")]) == 0.9  # --set wins
    cfg = dict(PRACTICAL_CONFIGS["practical"])
    cfg.pop("gndsc.switching")
    assert cfg == PRACTICAL_SETTINGS


def test_cli_run_practical(tmp_path, fmu_dir):
    import subprocess
    import sys

    out = tmp_path / "p.csv"
    r = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--practical", "--stop", "2", "--quiet",
                        "--fmus", str(fmu_dir), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "practical variant" in r.stderr
    import csv

    rows = list(csv.DictReader(open(out)))
    assert max(abs(float(x["gndsc.delta_e"])) for x in rows) <= DE_MAX


# ---- targets through the FMUs and the master, against the paper's laws -----------------------
def _pair(case, design, fmu_dir):
    from cosim.studies.practical_study import run_one

    return (run_one(case, design, "paper", fmu_dir=fmu_dir)["row"],
            run_one(case, design, "practical", fmu_dir=fmu_dir)["row"])


@pytest.mark.slow
@pytest.mark.parametrize("design", ["indirect", "direct"])
def test_nominal_30s_against_paper(design, fmu_dir):
    from cosim.studies.practical_study import NOMINAL

    case = dataclasses.replace(NOMINAL, stop=30.0)
    paper, prac = _pair(case, design, fmu_dir)
    assert prac["bounded"] and prac["peak_de_deg"] <= 30.0 + 1e-3
    assert abs(prac["e_h"]) <= 5.0 and abs(prac["e_V"]) <= 0.5
    if design == "indirect":  # docs/global_claim.md: the paper's indirect laws tumble with the limits on
        assert not paper["bounded"]
    else:  # the paper's direct design holds the nominal case within the limits; stay within 3x its TV
        assert paper["bounded"]
        assert prac["tv_de"] <= 3.0 * paper["tv_de"]


@pytest.mark.slow
@pytest.mark.parametrize("design,which", [("indirect", 1), ("direct", 1),
                                          ("indirect", 2), ("direct", 2)])  # 1: gamma0 = -0.04; 2: with q0 = -0.3
def test_recovery_against_paper(design, which, fmu_dir):
    from cosim.studies.practical_study import RECOVERY

    paper, prac = _pair(RECOVERY[which], design, fmu_dir)
    assert not paper["bounded"]  # docs/global_claim.md: gamma0 <= -0.024 diverges under the paper's laws
    assert prac["bounded"] and math.isfinite(prac["t_re"]) and prac["peak_de_deg"] <= 30.0 + 1e-3
    assert abs(prac["e_h"]) <= 5.0


# ---- not fragile: each band and cap of the set moved by -20 % / +20 % (in-process maths) --------
def _moved(design):
    from cosim.studies.practical_study import moved_names

    return [(m, f) for m in moved_names(design) for f in (0.8, 1.2)]


def _moved_params():
    out = []
    for d in ("indirect", "direct"):
        for m, f in [("none", 1.0)] + _moved(d):
            out.append(pytest.param(d, m, f, id=f"{d}-{m}-{f:g}"))
    return out


def test_every_band_and_cap_is_moved():
    for d in ("indirect", "direct"):
        assert {m for m, _ in _moved(d)} >= {"bl_tau", "gamma_d_max", "x2c_band", "x3c_max", "alpha_max",
                                                  "Phi_max"}


@pytest.mark.parametrize("design,moved,factor", _moved_params())
def test_combined_case_with_each_band_and_cap_moved_20_percent(design, moved, factor):
    """Issue 15, 'not fragile', on the combined case (gamma0 = -0.03, q0 = -0.3, 60 s): bounded,
    windows re-entered, |e_h(60 s)| <= 5 ft, |delta_e| <= 30 deg, with one band or cap of the design's
    set moved by -20 % or +20 % ("none": the set as it is)."""
    from cosim.studies.practical_study import DE_MAX as LIM, PRACTICAL_OPTIONS, RECOVERY, moved_options, run_inprocess

    o = PRACTICAL_OPTIONS(design) if moved == "none" else moved_options(design, moved, factor)
    r = run_inprocess(RECOVERY[2], design, o)
    assert r["bounded"] and math.isfinite(r["t_re"]), r
    assert r["peak_de_deg"] <= math.degrees(LIM) + 1e-9, r
    assert abs(r["e_h"]) <= 5.0, r


#: the moved runs that missed their target with the round-2 sets (docs/results.md, round 2: final
#: |e_h| 6.5-41.7 ft): case index into RECOVERY + LONG, design, band or cap, factor
_ROUND2_MISSES = [(1, "indirect", "x2c_band", 0.8), (0, "indirect", "alpha_max", 0.8),
                  (1, "indirect", "alpha_max", 0.8), (4, "indirect", "alpha_max", 0.8),
                  (6, "direct", "gamma_d_max", 0.8), (1, "direct", "alpha_max", 0.8),
                  (6, "direct", "alpha_max", 0.8),
                  # the PID's cap on Phi moved up (1.2): the indirect set with alpha_max = 0.10 rad tumbled
                  # here (more thrust, less trimmable alpha); 0.095 rad holds
                  (0, "indirect", "Phi_max", 1.2), (1, "indirect", "Phi_max", 1.2),
                  (4, "indirect", "Phi_max", 1.2)]


@pytest.mark.parametrize("which,design,moved,factor", _ROUND2_MISSES)
def test_round2_misses_meet_their_target(which, design, moved, factor):
    """Issue 15, 'not fragile': the moved runs that missed with the round-2 sets (or, Phi_max, with the
    first round-3 set) meet their target
    (recovery 60 s or gamma0 = -0.08 90 s: bounded, |e_h(T)| <= 5 ft; recovery: windows re-entered)."""
    from cosim.studies.practical_study import LONG, RECOVERY, moved_options, run_inprocess

    case = (RECOVERY + LONG)[which]
    r = run_inprocess(case, design, moved_options(design, moved, factor))
    assert r["target"] and r["bounded"] and abs(r["e_h"]) <= 5.0, r


@pytest.mark.parametrize("design", ["indirect", "direct"])
def test_nominal_elevator_activity_within_3x_paper_direct(design):
    """Issue 15: total variation of delta_e on the nominal 100 s at most 3x the paper's direct design
    (in-process; the paper's direct design stays within +-30 deg there, so the plant's limits do not
    act on it), with the nominal targets (|delta_e| <= 30 deg, |e_h| <= 0.1 ft, |e_V| <= 0.5 ft/s)."""
    from cosim.studies.inprocess import simulate, with_params
    from cosim.studies.practical_study import NOMINAL, PRACTICAL_OPTIONS, run_inprocess

    ref = simulate(H=0.01, stop=100.0, gndsc=with_params(design=DIRECT))["delta_e"]
    assert np.max(np.abs(ref)) < DE_MAX
    r = run_inprocess(NOMINAL, design, PRACTICAL_OPTIONS(design))
    assert r["target"], r
    assert r["tv_de"] <= 3.0 * float(np.sum(np.abs(np.diff(ref)))), r


def test_inprocess_path_equals_the_fmus(fmu_dir):
    """The in-process rows used for the +-20 % check are the FMU rows (same maths, same order)."""
    from cosim.studies.practical_study import NOMINAL, PRACTICAL_OPTIONS, run_inprocess, run_one

    case = dataclasses.replace(NOMINAL, stop=5.0)
    a = run_inprocess(case, "indirect", PRACTICAL_OPTIONS("indirect"))
    b = run_one(case, "indirect", "practical", fmu_dir=fmu_dir)["row"]
    for k in ("e_h", "e_V", "tv_de", "peak_de_deg"):
        assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-9), k


def test_campaign_practical_flag(tmp_path, fmu_dir):
    import subprocess
    import sys

    from cosim.studies.campaign_report import read_csv

    r = subprocess.run([sys.executable, "-m", "cosim.cli", "campaign", "--practical", "--serial", "--stop", "1",
                        "--no-plot", "--quiet", "--fmus", str(fmu_dir), "--out", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    (row,) = read_csv(tmp_path / "campaign.csv")
    assert float(row["gndsc.variant"]) == 1 and float(row["pid.Phi_max"]) == 1.0
    assert row["plant.limits"] in (True, "True", "true", 1, 1.0)


def test_results_section_is_the_generated_study():
    """docs/results.md carries docs/practical/practical_study.md (from its first table on) between the
    practical_study markers, so the section cannot drift from the study's output."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    gen = (root / "docs/practical/practical_study.md").read_text(encoding="utf-8")
    gen = gen[gen.index("#### "):].strip()
    text = (root / "docs/results.md").read_text(encoding="utf-8")
    a, b = "<!-- practical_study:begin -->\n", "<!-- practical_study:end -->"
    assert a in text and b in text
    assert text[text.index(a) + len(a):text.index(b)].strip() == gen
