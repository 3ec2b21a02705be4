"""Step-size sensitivity of the real closed loop (three FMUs through the fmpy master).

Horizons are short (5 s) and steps few: the full ladder is ``hfv-cosim sensitivity``'s job. The
tests use the *direct* design: its robust gains adapt from zero and stay small, so its elevator is
smooth (peak 27 deg) and the first-order zero-order-hold error is visible from 1 ms on. The indirect
design's robust terms are nearly sign functions and chatter while the states are outside the NN
windows (first ~20 s): its elevator differences between runs are dominated by that chatter, not by
the asymptotic coupling error (the command reports it; see the README).

Every run is recorded on a 40 ms grid (a multiple of every step used here) so that runs compare
point by point. Runs are cached for the module: each distinct case runs once.
"""
import math

import numpy as np
import pytest

from cosim.studies import sensitivity as S

STOP = 5.0
GRID = 0.04  # a multiple of every step used here (1, 2, 4, 5, 8, 10 ms)
_cache = {}


def case(H, scheme="dependency", design=2, fmu_steps=(), dt_max=0.005, stop=STOP):
    sets = {"gndsc.design": design, "plant.dt_max": dt_max}
    return S.Case(H, tuple(sorted(fmu_steps)), tuple(sorted(sets.items())), scheme, stop, GRID)


@pytest.fixture(scope="module")
def run(fmu_dir):
    def _run(c):
        if c not in _cache:
            o = S.run_case(c, fmu_dir)
            assert o.ok and o.bounded, f"{c}: {o.message}"
            _cache[c] = o
        return _cache[c]
    return _run


def err(a, b, col):
    return float(np.max(np.abs(a.data[col] - b.data[col])))


STATES = [("h", "plant.h"), ("V", "plant.V"), ("gamma", "plant.gamma")]


def reference(run):
    """Richardson-extrapolated solution from the dependency-ordered runs at 1 and 2 ms (first order):
    ``y* = 2 y(1 ms) - y(2 ms)``. A common reference for every scheme (they share the H -> 0 limit)."""
    a, b = run(case(0.001)), run(case(0.002))
    return {c: 2 * a.data[c] - b.data[c] for c in S.RECORD}


def err_ref(o, ref, col):
    return float(np.max(np.abs(o.data[col] - ref[col])))


def test_triple_order_and_lcm():
    assert S.triple_order(1.0, 2.0, 1, 2, 4) == pytest.approx(1.0, abs=1e-9)
    assert S.triple_order(1.0, 4.0, 1, 2, 4) == pytest.approx(2.0, abs=1e-9)
    # non-uniform ratios: y = C H -> differences 1 and 3 for H = 1, 2, 5
    assert S.triple_order(1.0, 3.0, 1, 2, 5) == pytest.approx(1.0, abs=1e-6)
    assert math.isnan(S.triple_order(0.0, 1.0, 1, 2, 4))
    assert S._lcm([0.001, 0.002, 0.005, 0.01, 0.02, 0.05]) == pytest.approx(0.1)
    assert S._lcm([0.0005, 0.01]) == pytest.approx(0.01)


@pytest.mark.slow
def test_errors_shrink_monotonically(run):
    """Dependency scheme, H = 1, 2, 4, 8 ms: every error against the 1 ms run grows strictly with H
    (the whole ladder is in the asymptotic range for the direct design at 5 s)."""
    steps = [0.001, 0.002, 0.004, 0.008]
    ref = run(case(steps[0]))
    for name, col, unit, scale in S.VARIABLES:
        e = [err(run(case(H)), ref, col) for H in steps[1:]]
        assert e[0] > 0 and all(b > a for a, b in zip(e, e[1:])), (name, e)


@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["dependency", "jacobi", "gauss-seidel"])
def test_zoh_order_is_one(run, scheme):
    """Observed order of the ZOH coupling error from the Richardson triple (1, 2, 4 ms) of each scheme.

    Band asserted: 0.8 <= p <= 1.25 for h, V, gamma. Zero-order hold is first order (measured
    1.0-1.1 on a mass-spring pair); measured here 0.96-1.00. The band leaves room for the
    next-order term at 4 ms, and excludes 0.5 or 2 (a wrong scheme or an exchange that is not a
    plain ZOH would show there). The elevator (an algebraic output of the sampled law, with the
    steep k1 = 20 path of the direct design) is held to the looser 0.5 <= p <= 1.5: Gauss-Seidel
    gives 0.73 at (1, 2, 4) ms, its neighbour differences being the end-of-step look-ahead of the
    controller not yet in the asymptotic range. Jacobi at 4 ms still holds over 5 s (it diverges on
    the 100 s scenario above ~2 ms), which is why the triple stops at 4 ms.
    """
    a, b, c = (run(case(H, scheme)) for H in (0.001, 0.002, 0.004))
    for name, col, unit, scale in S.VARIABLES:
        p = S.triple_order(err(b, a, col), err(c, b, col), 0.001, 0.002, 0.004)
        lo, hi = (0.5, 1.5) if name == "delta_e" else (0.8, 1.25)
        assert lo <= p <= hi, (scheme, name, p)


@pytest.mark.slow
def test_gauss_seidel_not_worse_than_jacobi(run):
    """At equal step (1 and 2 ms), against the common extrapolated reference.

    Gauss-Seidel (system order plant, gndsc, pid) has a smaller velocity error than Jacobi (about
    6x: Jacobi gives the PID the velocity one step old) and a smaller elevator error. Its altitude
    and flight-path errors are *larger* than Jacobi's, by about 25 %: the controllers step after the
    plant and advance their internal states over [t, t+H] with the measurement at t+H held, a
    first-order error of the other sign than the ZOH's, which Jacobi's extra delay partly cancels
    (documented in the README). Asserted: V and delta_e GS <= Jacobi, h and gamma GS <= 1.5 Jacobi.
    """
    ref = reference(run)
    for H in (0.001, 0.002):
        gs, jac = run(case(H, "gauss-seidel")), run(case(H, "jacobi"))
        for name, col, unit, scale in S.VARIABLES:
            eg, ej = err_ref(gs, ref, col), err_ref(jac, ref, col)
            factor = 1.0 if name in ("V", "delta_e") else 1.5
            assert eg <= factor * ej, (H, name, eg, ej)


def test_plant_solver_error_far_below_coupling(run):
    """At the default settings (H = 10 ms, dt_max = 5 ms): the RK4 error (5 ms against 1.25 ms
    substeps at the same H) is below 1e-3 of the coupling error (10 ms against 5 ms at the same
    dt_max, itself about half the 10 ms coupling error for a first-order error). RK4 is fourth order
    on a smooth plant between communication points; the ZOH is first order."""
    H = 0.01
    rk_coarse, rk_fine = run(case(H, dt_max=0.005)), run(case(H, dt_max=0.00125))
    half = run(case(0.005, dt_max=0.005))
    for name, col, unit, scale in S.VARIABLES:
        e_plant = err(rk_coarse, rk_fine, col)
        e_coupling = err(rk_coarse, half, col)
        assert e_plant <= 1e-3 * e_coupling, (name, e_plant, e_coupling)


@pytest.mark.parametrize("k", [2, 5])
def test_multirate_between_uniform_runs(run, k):
    """Controller at k x the 1 ms base step (plant and PID at 1 ms) against the uniform runs at 1 ms
    (y_f) and k ms (y_c).

    "Between" is measured as the position of the multi-rate run on the segment from y_f to y_c:
    lambda = <y_m - y_f, y_c - y_f> / |y_c - y_f|^2 over the grid. Asserted 0 <= lambda <= 1.01 for
    every variable, and lambda >= 0.95 for h, gamma, delta_e: measured 1.000 (h, gamma, delta_e) and
    0.97 (V), i.e. the controller's sample time sets the whole coupling error of the altitude loop;
    the plant's and the PID's faster steps take away only a part of the velocity error. Against
    the common reference, the max error is at least the 1 ms run's and at most 1.1 x the k ms run's
    (V: measured 1.04-1.06 x, the part of the difference not along y_c - y_f).
    """
    ref = reference(run)
    fine, coarse = run(case(0.001)), run(case(0.001 * k))
    multi = run(case(0.001, fmu_steps=(("gndsc", 0.001 * k),)))
    for name, col, unit, scale in S.VARIABLES:
        dc = coarse.data[col] - fine.data[col]
        dm = multi.data[col] - fine.data[col]
        lam = float(np.dot(dm, dc) / np.dot(dc, dc))
        assert 0.0 <= lam <= 1.01, (k, name, lam)
        if name != "V":
            assert lam >= 0.95, (k, name, lam)
        ef, em, ec = err_ref(fine, ref, col), err_ref(multi, ref, col), err_ref(coarse, ref, col)
        assert ef <= em <= 1.1 * ec, (k, name, ef, em, ec)


@pytest.mark.parametrize("k", [2, 5])
def test_multirate_schedule_is_exact(fmu_dir, k):
    """The controller steps exactly at the multiples of k*H: its outputs (read only at its own
    points) are held in between and change at each of its points; the plant moves at every point."""
    import cosim

    H = 0.001
    res = cosim.run(step=H, fmu_steps={"gndsc": k * H}, stop=0.5, fmu_dir=fmu_dir, set={"gndsc.design": 2},
                    record=["gndsc.h_r", "gndsc.delta_e", "plant.h"])
    n = np.rint(res.time / H).astype(int)
    assert np.array_equal(n, np.arange(len(n)))  # every base point recorded, on the exact grid
    for col in ("gndsc.h_r", "gndsc.delta_e"):
        y = res[col]
        own = n % k == 0
        for j in range(1, len(n)):
            if own[j]:
                assert y[j] != y[j - 1], (col, j)
            else:
                assert y[j] == y[j - 1], (col, j)  # held bit for bit
    assert np.all(np.diff(res["plant.h"])[5:] != 0)


def test_ladder_analysis_and_outputs(fmu_dir, tmp_path):
    """The command's pipeline on a tiny ladder (indirect design, 1 s): table, CSV, plot, tracking."""
    lads = S.sensitivity("indirect", fmu_dir=fmu_dir, steps=[0.005, 0.01, 0.02], stop=1.0,
                         dt_max=[0.0025, 0.005, 0.01], plant_step=0.01)
    assert [lad.kind for lad in lads] == list(S.KINDS)
    com = lads[0]
    assert com.rows[0]["h_max"] == 0.0 and com.rows[1]["h_max"] > 0
    assert com.largest_tracking == 0.02
    assert set(com.finest) == {v[0] for v in S.VARIABLES}
    assert "p(h)" in S.table(com) and S.table(com, markdown=True).startswith("| ")
    assert any("dominates" in line for line in S.dominance(lads))
    csv = S.write_csv(lads, tmp_path / "s.csv", "indirect")
    png = S.plot(lads, tmp_path / "s.png")
    assert len(csv.read_text().splitlines()) == 1 + 3 + 3 + 3
    assert png.stat().st_size > 1000
    # the run (1 s) stops before the settled window (t >= 30 s): the settled columns are empty,
    # not a repeat of the whole-run values
    assert com.rows[1]["delta_e_max"] > 0 and math.isnan(com.rows[1]["delta_e_max_settled"])
    import csv as _csv
    rows = list(_csv.DictReader(csv.open()))
    assert rows[1]["delta_e_max_settled"] == "" and rows[1]["h_rms_settled"] == "" and rows[1]["h_max"] != ""
