"""The plant maths (fmus/hfv_plant/model.py) against docs/model.md and analytic facts."""
import dataclasses
import math

import numpy as np
import pytest

from fmus.hfv_plant import model
from fmus.hfv_plant.model import PlantParams, derivatives, forces, integrate, rk4_step, substeps, trim

DEG = math.pi / 180.0
V0, H0 = 7850.0, 86000.0


@pytest.fixture(scope="module")
def trim_point():
    return trim(V0, H0)


def test_trim_matches_model_md(trim_point):
    # docs/model.md: level-flight trim at V = 7850 ft/s, h = 86000 ft is
    # alpha = 3.712 deg, Phi = 0.1621, delta_e = 16.44 deg (tolerances: half the last printed digit).
    alpha, delta_e, Phi = trim_point
    assert alpha / DEG == pytest.approx(3.712, abs=5e-4)
    assert Phi == pytest.approx(0.1621, abs=5e-5)
    assert delta_e / DEG == pytest.approx(16.44, abs=5e-3)


def test_trim_residual_is_zero(trim_point):
    alpha, delta_e, Phi = trim_point
    Vdot, hdot, alphadot, gammadot, qdot = derivatives((V0, H0, alpha, 0.0, 0.0), delta_e, Phi)
    assert abs(Vdot) < 1e-9          # ft/s^2
    assert hdot == 0.0               # V sin(0)
    assert abs(gammadot) < 1e-12     # rad/s
    assert abs(alphadot) < 1e-12
    assert abs(qdot) < 1e-12         # rad/s^2


def test_forces_by_hand_at_reference_altitude():
    # h = h0_ref = 85000 ft: rho = rho0 = 6.7429e-5, V = 7000: qbar = 6.7429e-5 * 7000**2 / 2
    V, h, alpha, delta_e, Phi = 7000.0, 85000.0, 0.05, 0.1, 0.3
    T, D, L, Myy, qbar = forces(V, h, alpha, delta_e, Phi)
    qbar_hand = 1652.0105  # = 0.5 * 6.7429e-5 * 4.9e7
    assert qbar == pytest.approx(qbar_hand, rel=1e-12)
    qS = qbar_hand * 17.0
    assert L == pytest.approx(qS * (-1.8714e-2 + 4.6773 * 0.05), rel=1e-12)
    assert D == pytest.approx(qS * (5.8224 * 0.05**2 - 4.5315e-2 * 0.05 + 1.0131e-2), rel=1e-12)
    T_hand = ((-3.7693e5 * 0.3 - 3.7225e4) * 0.05**3 + (2.6814e4 * 0.3 - 1.7277e4) * 0.05**2
              + (3.5542e4 * 0.3 - 2.4216e3) * 0.05 + (6.3785e3 * 0.3 - 1.0090e2))
    assert T == pytest.approx(T_hand, rel=1e-12)
    M_hand = 8.36 * T_hand + qS * 17.0 * (6.2926 * 0.05**2 + 2.1335 * 0.05 + 0.18979 - 1.2897 * 0.1)
    assert Myy == pytest.approx(M_hand, rel=1e-12)


def test_forces_by_hand_at_zero_alpha_and_density_law():
    # alpha = 0: T = b7*Phi + b8 = 6378.5*0.5 - 100.9 = 3088.35 lbf/ft; L = qbar*S*CL_0; D = qbar*S*CD_0.
    # h = 85000 + 21358.8 ft (one scale height up): rho = rho0/e.
    V, h = 7850.0, 85000.0 + 21358.8
    T, D, L, Myy, qbar = forces(V, h, 0.0, 0.0, 0.5)
    qbar_hand = 0.5 * 6.7429e-5 / math.e * 7850.0**2
    assert qbar == pytest.approx(qbar_hand, rel=1e-12)
    assert T == pytest.approx(3088.35, rel=1e-12)
    assert L == pytest.approx(qbar_hand * 17.0 * -1.8714e-2, rel=1e-12)
    assert D == pytest.approx(qbar_hand * 17.0 * 1.0131e-2, rel=1e-12)
    assert Myy == pytest.approx(8.36 * 3088.35 + qbar_hand * 17.0 * 17.0 * 0.18979, rel=1e-12)


def test_derivatives_kinematics():
    # hdot = V sin(gamma), alphadot + gammadot = q, qdot = Myy/Iyy, Vdot and gammadot as (1), (3).
    x = (7500.0, 87000.0, 0.06, 0.02, -0.01)
    de, Phi = 0.2, 0.25
    Vdot, hdot, alphadot, gammadot, qdot = derivatives(x, de, Phi)
    T, D, L, Myy, _ = forces(x[0], x[1], x[2], de, Phi)
    assert hdot == pytest.approx(7500.0 * math.sin(0.02), rel=1e-15)
    assert alphadot + gammadot == pytest.approx(-0.01, abs=1e-15)
    assert qdot == pytest.approx(Myy / 5.0e5, rel=1e-14)
    assert Vdot == pytest.approx((T * math.cos(0.06) - D) / 300.0 - 32.174 * math.sin(0.02), rel=1e-13)
    assert gammadot == pytest.approx((L + T * math.sin(0.06)) / (300.0 * 7500.0)
                                     - 32.174 * math.cos(0.02) / 7500.0, rel=1e-12)


GROUPS = {
    "dCL": ("CL_0", "CL_a"),
    "dCD": ("CD_0", "CD_a", "CD_a2"),
    "dCM": ("CM_0", "CM_a", "CM_a2"),
    "dCMde": ("CM_de",),
    "dT": ("b1", "b2", "b3", "b4", "b5", "b6", "b7", "b8"),
}


@pytest.mark.parametrize("pert", sorted(GROUPS))
def test_perturbation_scales_only_its_group(pert):
    nominal = PlantParams().coefficients()
    perturbed = PlantParams(**{pert: 0.2}).coefficients()
    for name in nominal._fields:
        expected = getattr(nominal, name) * (1.2 if name in GROUPS[pert] else 1.0)
        assert getattr(perturbed, name) == pytest.approx(expected, rel=1e-15), name


def test_perturbation_scales_forces():
    args = (7600.0, 85500.0, 0.055, 0.15, 0.2)
    T, D, L, Myy, qbar = forces(*args, PlantParams())
    assert forces(*args, PlantParams(dCL=-0.3))[2] == pytest.approx(0.7 * L, rel=1e-14)
    assert forces(*args, PlantParams(dCD=0.4))[1] == pytest.approx(1.4 * D, rel=1e-14)
    assert forces(*args, PlantParams(dT=0.1))[0] == pytest.approx(1.1 * T, rel=1e-14)
    # Moment: zT*T + qbar*S*cbar*C_M, with C_M's alpha part scaled by dCM and CM_de by dCMde.
    qSc = qbar * 17.0 * 17.0
    M_alpha = qSc * (6.2926 * 0.055**2 + 2.1335 * 0.055 + 0.18979)
    M_de = qSc * (-1.2897 * 0.15)
    assert forces(*args, PlantParams(dCM=0.5, dCMde=-0.5))[3] == pytest.approx(
        8.36 * T + 1.5 * M_alpha + 0.5 * M_de, rel=1e-12)
    assert forces(*args, PlantParams(dCL=0.3, dCD=0.3, dCM=0.3, dCMde=0.3))[4] == qbar


def test_params_are_immutable_and_replace_recomputes():
    p = PlantParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.dCL = 0.1
    q = dataclasses.replace(p, dCL=0.1)
    assert q.coefficients().CL_a == pytest.approx(1.1 * 4.6773, rel=1e-15)
    assert "_coeffs" not in [f.name for f in dataclasses.fields(p)]


def test_trim_holds_under_integration(trim_point):
    alpha, delta_e, Phi = trim_point
    x = integrate((V0, H0, alpha, 0.0, 0.0), delta_e, Phi, 0.5, 0.005)
    # Unstable short period (~1.8/s): 0.5 s amplifies the 1e-13 trim residual by ~e, no more.
    assert x[0] == pytest.approx(V0, abs=1e-8)
    assert x[1] == pytest.approx(H0, abs=1e-8)
    assert x[2] == pytest.approx(alpha, abs=1e-11)
    assert abs(x[3]) < 1e-11 and abs(x[4]) < 1e-11


def test_substep_count():
    assert substeps(0.01, 0.005) == 2
    assert substeps(0.07, 0.01) == 7      # 0.07/0.01 = 7.000000000000001 in floating point
    assert substeps(0.0123, 0.005) == 3
    assert substeps(1e-4, 0.005) == 1
    assert substeps(0.005, 0.005) == 1


def test_integrate_lands_exactly_on_the_horizon(trim_point):
    alpha, delta_e, Phi = trim_point
    x0 = (V0, H0, 3.5 * DEG, 0.0, 0.0)
    H = 0.0123  # not a multiple of dt_max: 3 substeps of exactly H/3
    x = x0
    for _ in range(3):
        x = rk4_step(x, delta_e, Phi, H / 3)
    assert integrate(x0, delta_e, Phi, H, 0.005) == x


def test_rk4_observed_order_is_four(trim_point):
    alpha, delta_e, Phi = trim_point
    x0 = (V0, H0, 3.5 * DEG, 0.0, 0.0)   # the paper's off-trim start
    H = 1.0
    x1, x2, x3 = (np.array(integrate(x0, delta_e, Phi, H, dt)) for dt in (0.1, 0.05, 0.025))
    scale = np.array([1.0, 1.0, 1e-4, 1e-4, 1e-4])  # ft/s, ft vs rad, rad/s
    e12 = np.max(np.abs(x1 - x2) / scale)
    e23 = np.max(np.abs(x2 - x3) / scale)
    order = math.log2(e12 / e23)
    assert order == pytest.approx(4.0, abs=0.3)


def _jacobian(x, de, Phi):
    x = np.asarray(x, dtype=float)
    steps = np.array([1e-2, 1e-1, 1e-7, 1e-7, 1e-7])
    J = np.empty((5, 5))
    for j in range(5):
        xp, xm = x.copy(), x.copy()
        xp[j] += steps[j]
        xm[j] -= steps[j]
        J[:, j] = (np.array(derivatives(xp, de, Phi)) - np.array(derivatives(xm, de, Phi))) / (2 * steps[j])
    return J


def test_short_period_is_open_loop_unstable(trim_point):
    # docs/model.md: the short-period mode is open-loop unstable, real poles near +-1.7 1/s.
    alpha, delta_e, Phi = trim_point
    eig = np.linalg.eigvals(_jacobian((V0, H0, alpha, 0.0, 0.0), delta_e, Phi))
    unstable = eig[eig.real > 1e-6]
    assert len(unstable) == 1
    assert abs(unstable[0].imag) == 0.0
    assert unstable[0].real == pytest.approx(1.7, rel=0.3)
    stable_real = eig[(np.abs(eig.imag) == 0.0) & (eig.real < -0.5)]
    assert len(stable_real) == 1 and stable_real[0].real == pytest.approx(-1.7, rel=0.3)


def test_nominal_is_default():
    assert model.NOMINAL == PlantParams()
    assert forces(7850.0, 86000.0, 0.06, 0.2, 0.2) == forces(7850.0, 86000.0, 0.06, 0.2, 0.2,
                                                               PlantParams().coefficients())
