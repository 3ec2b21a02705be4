"""Rollback in the fmpy master (``rollback_tol``): a step-doubling estimate, FMU states saved and
restored, rejected steps retaken as halves; the result is bit for bit the trajectory of the steps
it kept, taken directly."""
import contextlib
import io
import math
from pathlib import Path

import numpy as np
import pytest

import cosim
import fmus
from cosim.cli import main
from cosim.errors import CosimError
from mock_fmus.build import HERE, write_system

STOP, H = 1.0, 0.01  # the real three-FMU system over 1 s


@pytest.fixture(scope="session")
def state_mocks(tmp_path_factory):
    """The mock FMUs built declaring canGetAndSetFMUstate (their CoSimSlave base implements it)."""
    from pythonfmu import FmuBuilder

    out = tmp_path_factory.getbasetemp() / "mock_fmus_state"
    out.mkdir(exist_ok=True)
    for name in ("MockGain", "MockIntegrator"):
        with contextlib.redirect_stdout(io.StringIO()):
            FmuBuilder.build_FMU(HERE / f"{name}.py", dest=out, project_files=[Path(fmus.__file__).resolve().parent],
                                 canGetAndSetFMUstate=True, canSerializeFMUstate=True)
    return out


@pytest.fixture
def loop(state_mocks, tmp_path):
    # x' = -2x through a gain with feedthrough: one step of h multiplies x by (1 - 2h)
    return write_system(tmp_path / "loop.ssd",
                        {"integ": state_mocks / "MockIntegrator.fmu", "gain": state_mocks / "MockGain.fmu"},
                        ["integ.x -> gain.u", "gain.y -> integ.u"], [("gain", "k", -2.0, "Real")], stop=1.0, step=0.1)


def _real(fmu_dir, **kw):
    kw.setdefault("stop", STOP)
    return cosim.run(fmu_dir=fmu_dir, build=False, **kw)


def _consistent(rb, n_base, units):
    # every rejection replaces one step by two; the kept steps cover the span exactly
    assert sum(rb["steps_by_size"].values()) == n_base + rb["rejected"]
    assert sum(round(size / rb["min_step"]) * c for size, c in rb["steps_by_size"].items()) == n_base * units
    assert rb["smallest_step"] == min(rb["steps_by_size"])


# ---- (1) exactness: every step refined == the plain run at the smaller step ---------------------
@pytest.mark.parametrize("scheme", ["dependency", "jacobi", "gauss-seidel"])
@pytest.mark.parametrize("k", [1, 2])
def test_mock_all_refined_equals_plain_smaller_step(loop, scheme, k):
    r = cosim.run(loop, scheme=scheme, rollback_tol=1e-300, min_step=0.1 / 2 ** k)
    p = cosim.run(loop, scheme=scheme, step=0.1 / 2 ** k, output_interval=0.1)
    assert np.array_equal(r.data, p.data)
    assert list(r.time) == [n * 0.1 for n in range(11)]
    rb = r.stats["rollback"]
    assert rb["rejected"] == 10 * (2 ** k - 1) and rb["smallest_step"] == 0.1 / 2 ** k
    assert rb["steps_by_size"] == {0.1 / 2 ** k: 10 * 2 ** k}
    _consistent(rb, 10, 2 ** k)


def test_real_system_all_refined_equals_plain_half_step(fmu_dir):
    r = _real(fmu_dir, step=H, rollback_tol=1e-300, min_step=H / 2)
    p = _real(fmu_dir, step=H / 2, output_interval=H)
    assert r.columns == p.columns and np.array_equal(r.data, p.data)
    q = _real(fmu_dir, step=H)
    assert not np.array_equal(r.data, q.data)  # the refinement is not vacuous
    assert r.stats["rollback"]["rejected"] == 100
    _consistent(r.stats["rollback"], 100, 2)


def test_real_system_quarter_steps(fmu_dir):
    r = _real(fmu_dir, step=2 * H, stop=0.4, rollback_tol=1e-300, min_step=H / 2)
    p = _real(fmu_dir, step=H / 2, stop=0.4, output_interval=2 * H)
    assert np.array_equal(r.data, p.data)
    assert r.stats["rollback"]["rejected"] == 20 * 3


# ---- (2) a huge tolerance: exactly the plain run ------------------------------------------------
def test_huge_tolerance_is_the_plain_run(loop, fmu_dir):
    for scheme in ("dependency", "jacobi", "gauss-seidel"):
        r = cosim.run(loop, scheme=scheme, rollback_tol=1e300)
        assert np.array_equal(r.data, cosim.run(loop, scheme=scheme).data)
        assert r.stats["rollback"]["rejected"] == 0 and r.stats["rollback"]["smallest_step"] == 0.1
    r = _real(fmu_dir, step=H, rollback_tol=1e300)
    assert np.array_equal(r.data, _real(fmu_dir, step=H).data)
    assert r.stats["rollback"]["rejected"] == 0 and r.stats["rollback"]["estimates"] == 100


# ---- (3) mixed: rejections only where the estimate is large -------------------------------------
def test_mock_mixed_known_answer(loop):
    # a step of h from x: x -> (1-2h)x, two halves: x -> (1-h)^2 x; watched: integ.x and gain.y = -2x,
    # estimate max(x h^2 / max(1, (1-h)^2 x), 2x h^2 / max(1, 2(1-h)^2 x)). With h = 0.1 and
    # tol = 0.005 a step is rejected while x > 0.25: the first 7 (x = 1, .81, ..., .282), then kept.
    r = cosim.run(loop, rollback_tol=0.005, min_step=0.05)
    rb = r.stats["rollback"]
    assert rb["rejected"] == 7 and rb["steps_by_size"] == {0.1: 3, 0.05: 14}
    _consistent(rb, 10, 2)
    ref = [1.0]
    for n in range(10):
        ref.append(ref[-1] * (0.81 if ref[-1] > 0.25 else 0.8))
    assert np.allclose(r["integ.x"], ref, rtol=1e-13, atol=0)
    x = np.array(ref[:10])
    est = np.maximum(0.01 * x / np.maximum(1.0, 0.81 * x), 0.02 * x / np.maximum(1.0, 1.62 * x))
    assert np.allclose(rb["base_estimates"], est, rtol=1e-9)


def test_real_system_mixed_lies_between(fmu_dir):
    coarse = _real(fmu_dir, step=H, rollback_tol=1e300)
    fine = _real(fmu_dir, step=H / 2, output_interval=H)
    est = coarse.stats["rollback"]["base_estimates"]
    tol = float(np.median(est))
    r = _real(fmu_dir, step=H, rollback_tol=tol, min_step=H / 2)
    rb = r.stats["rollback"]
    be = rb["base_estimates"]
    assert len(be) == 100 and rb["estimates"] == 100
    rejected = be > tol
    assert rb["rejected"] == int(rejected.sum()) and 0 < rb["rejected"] < 100
    _consistent(rb, 100, 2)
    # up to the first rejection, the run is the plain H run bit for bit
    first = int(np.argmax(rejected))
    assert np.array_equal(r.data[:first + 1], coarse.data[:first + 1])
    assert np.array_equal(be[:first], est[:first])
    # the result lies between the H and H/2 runs (scaled max distance to the H/2 run)
    scale = np.maximum(np.abs(fine.data[:, 1:]), 1.0)
    d_mixed = np.max(np.abs(r.data[:, 1:] - fine.data[:, 1:]) / scale)
    d_coarse = np.max(np.abs(coarse.data[:, 1:] - fine.data[:, 1:]) / scale)
    print(f"tol {tol:.3g}: {rb['rejected']} rejected; distance to H/2: mixed {d_mixed:.3e}, H {d_coarse:.3e}")
    assert 0.0 < d_mixed < d_coarse


def test_strict_errors_when_the_minimum_step_is_not_enough(loop):
    with pytest.raises(CosimError, match=r"rollback: error estimate .* > tolerance 1e-300 at t = 0 s with the minimum step 0.05 s"):
        cosim.run(loop, rollback_tol=1e-300, min_step=0.05, rollback_strict=True)


# ---- (4) bad options: one-line errors, CLI exit 2 -----------------------------------------------
@pytest.mark.parametrize("kw,msg", [
    (dict(rollback_tol=0.0), r"rollback tolerance 0.0: expected a finite value > 0"),
    (dict(rollback_tol=-1.0), r"rollback tolerance -1.0"),
    (dict(rollback_tol=math.inf), r"rollback tolerance inf"),
    (dict(rollback_tol=math.nan), r"rollback tolerance nan"),
    (dict(rollback_tol=1e-3, min_step=0.03), r"min step 0.03 s is not the step 0.1 s divided by a power of two"),
    (dict(rollback_tol=1e-3, min_step=0.1), r"min step 0.1 s: expected a finite value > 0 and below the step"),
    (dict(rollback_tol=1e-3, min_step=-0.05), r"min step -0.05 s"),
    (dict(min_step=0.05), r"min step: only used with a rollback tolerance"),
    (dict(rollback_tol=1e-3, fmu_steps={"gain": 0.2}), r"cannot be combined with --fmu-step"),
])
def test_bad_options(loop, kw, msg):
    with pytest.raises(CosimError, match=msg) as e:
        cosim.run(loop, **kw)
    assert "\n" not in str(e.value)


def test_fmu_without_state_support_is_refused(tmp_path):
    from mock_fmus.build import build_mocks

    m = build_mocks(tmp_path / "plain")
    ssd = write_system(tmp_path / "s.ssd", {"src": m / "MockSource.fmu"}, [], stop=1.0, step=0.1)
    with pytest.raises(CosimError, match=r"src: FMU MockSource.fmu cannot get and set its state"):
        cosim.run(ssd, rollback_tol=1e-3)


@pytest.mark.parametrize("args,msg", [
    (["--rollback-tol", "0"], "rollback tolerance 0.0"),
    (["--rollback-tol", "1e-3", "--min-step", "0.003"], "is not the step 0.01 s divided by a power of two"),
    (["--min-step", "0.005"], "only used with a rollback tolerance"),
    (["--rollback-tol", "1e-3", "--fmu-step", "gndsc=0.02"], "cannot be combined with --fmu-step"),
])
def test_cli_bad_options_exit_2(fmu_dir, tmp_path, capsys, args, msg):
    rc = main(["run", "--fmus", str(fmu_dir), "--stop", "0.1", "--out", str(tmp_path / "r.csv"), "--quiet"] + args)
    err = capsys.readouterr().err
    assert rc == 2 and msg in err
    assert len(err.strip().splitlines()) == 1


def test_cli_reports_rejections(fmu_dir, tmp_path, capsys):
    rc = main(["run", "--fmus", str(fmu_dir), "--stop", "0.1", "--out", str(tmp_path / "r.csv"), "--quiet",
               "--rollback-tol", "1e-300", "--min-step", "0.005"])
    assert rc == 0
    assert "rollback: 10 rejected of 10 estimates, smallest step 0.005 s" in capsys.readouterr().err
