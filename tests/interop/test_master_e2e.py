"""The default system (plant, gndsc, pid) end to end, and its exported .ssp in libcosim.

libcosim cross-check. libcosim's fixed-step algorithm is Jacobi-like: every simulator steps,
then the connected values move, so each link through a direct-feedthrough output (gndsc.delta_e,
pid.Phi) carries one extra step of delay. It is compared with this master's ``jacobi`` scheme,
where it agrees to round-off: measured max |difference| / range about 1e-13 for h, V, Phi and
1e-10 for delta_e over 3 s at 10 ms (the difference being only the order of floating-point
sums), so the tolerance is 1e-7 of each signal's range. Initialization agrees too: libcosim's
first sample equals this master's consistent initial values (the FMUs compute their outputs from
the inputs seen until the first doStep, whichever exchange the importer does). Against the
default ``dependency`` scheme the trajectories differ by design (no extra delay there), by an
amount of the order of the effect of one step of delay: that is asserted to be much larger.
"""
import numpy as np
import pytest

import cosim
from cosim.structure import export_ssp
from helpers import libcosim_ssp

CONTRACT = ["plant.V", "plant.h", "plant.alpha", "plant.gamma", "plant.theta", "plant.q", "plant.T", "plant.D",
            "plant.L", "plant.Myy", "plant.qbar", "gndsc.delta_e", "gndsc.h_r", "gndsc.e_h", "gndsc.m1", "gndsc.m3",
            "gndsc.norm_w1", "gndsc.norm_w3", "gndsc.u1r", "gndsc.u3r", "pid.Phi", "pid.V_r", "pid.e_V"]


@pytest.fixture(scope="module")
def nominal(fmu_dir):
    return cosim.run(fmu_dir=fmu_dir, stop=5.0)


def test_default_system_runs_and_records_every_output(nominal):
    r = nominal
    assert set(CONTRACT) <= set(r.columns)
    assert list(r.time) == [n * 0.01 for n in range(501)]
    assert np.all(np.isfinite(r.data))
    assert r.stats["scheme"] == "dependency" and r.stats["steps"] == 500


def test_first_row_is_the_initial_state_not_zeros(nominal):
    r = nominal
    assert r["plant.V"][0] == 7850.0 and r["plant.h"][0] == 86000.0
    assert r["plant.alpha"][0] == pytest.approx(np.radians(3.5), rel=1e-12)
    # the controller saw the real altitude in initialization: its reference starts there
    assert r["gndsc.h_r"][0] == 86000.0 and r["gndsc.e_h"][0] == 0.0
    assert r["pid.V_r"][0] == 7850.0 and r["pid.e_V"][0] == 0.0
    # the plant's thrust at t = 0 is computed from the Phi the PID gives at t = 0
    assert r["plant.T"][0] != 0.0 or r["pid.Phi"][0] == 0.0


def test_direct_design_and_no_switching_run(fmu_dir):
    r = cosim.run(fmu_dir=fmu_dir, stop=2.0, set={"gndsc.design": 2, "gndsc.switching": False},
                  record=["gndsc.*", "plant.h"])
    assert np.all(np.isfinite(r.data)) and r.columns[0].startswith("gndsc.")


def test_multi_rate_controller_holds_its_output(fmu_dir):
    r = cosim.run(fmu_dir=fmu_dir, stop=1.0, fmu_steps={"gndsc": 0.02, "pid": 0.05},
                  record=["gndsc.delta_e", "pid.Phi", "plant.h"])
    de, phi = r["gndsc.delta_e"], r["pid.Phi"]
    assert np.all(de[1:-1:2] == de[0:-2:2])            # changes only every 2nd base step
    blocks = phi[:100].reshape(20, 5)
    assert np.all(blocks == blocks[:, :1])             # every 5th
    assert r.stats["decimations"] == {"plant": 1, "gndsc": 2, "pid": 5}


def test_exported_ssp_runs_like_the_default_system(fmu_dir, tmp_path, nominal):
    ex = cosim.Execution(fmu_dir=fmu_dir, stop=5.0)
    ssp = export_ssp(ex.system, tmp_path / "hfv.ssp", ex.paths, ex.descriptions)
    r = cosim.run(ssp)
    assert r.columns == nominal.columns
    assert np.array_equal(r.data, nominal.data)


def test_exported_ssp_in_libcosim_matches_the_jacobi_scheme(fmu_dir, tmp_path):
    pytest.importorskip("libcosimpy")
    stop, h = 3.0, 0.01
    ex = cosim.Execution(fmu_dir=fmu_dir, stop=stop, step=h)
    ssp = export_ssp(ex.system, tmp_path / "hfv.ssp", ex.paths, ex.descriptions)
    cols = ["plant.h", "plant.V", "plant.alpha", "plant.q", "gndsc.delta_e", "pid.Phi"]
    lc = libcosim_ssp(ssp, stop, h, cols)
    k = len(lc["time"])
    assert k >= int(stop / h) and np.allclose(lc["time"], np.arange(k) * h, atol=1e-12)
    jac = cosim.run(ssp, scheme="jacobi", record=cols)
    dep = cosim.run(ssp, record=cols)
    for c in cols:
        steps, values = lc[c]
        scale = np.ptp(jac[c]) + 1e-300
        err_j = np.max(np.abs(values - jac[c][steps])) / scale
        err_d = np.max(np.abs(values - dep[c][steps])) / scale
        assert err_j <= 1e-7, (c, err_j)
        assert err_d > 1e3 * max(err_j, 1e-12), (c, err_d, err_j)


def test_multi_rate_ssp_in_libcosim_matches_jacobi_decimation(fmu_dir, tmp_path):
    """The per-component step travels as osp:StepSizeHint and the base step as the fixed-step
    annotation: libcosim opens the archive with no step given and decimates like this master."""
    pytest.importorskip("libcosimpy")
    ex = cosim.Execution(fmu_dir=fmu_dir, stop=1.0, fmu_steps={"gndsc": 0.02, "pid": 0.03})
    ssp = export_ssp(ex.system, tmp_path / "mr.ssp", ex.paths, ex.descriptions)
    cols = ["plant.h", "gndsc.delta_e", "pid.Phi"]
    lc = libcosim_ssp(ssp, 1.0, 0.01, cols, given_step=False)
    jac = cosim.run(ssp, scheme="jacobi", record=cols)
    assert list(lc["gndsc.delta_e"][0][:4]) == [0, 2, 4, 6] and list(lc["pid.Phi"][0][:3]) == [0, 3, 6]
    for c in cols:
        steps, values = lc[c]
        assert np.max(np.abs(values - jac[c][steps])) <= 1e-7 * np.ptp(jac[c]), c
