"""hfv-cosim campaign: run lists (grid, seeded Monte Carlo), summary rows, Dask runs equal to serial
runs, failed runs and killed workers reported per run, CSV, figures and the CLI."""
import math
import os
import sys

import numpy as np
import pytest

from cosim.studies import campaign as C
from cosim.cli import main
from cosim.errors import CosimError

STOP = 3.0


def same(a: dict, b: dict) -> bool:
    """Exact equality of two rows (NaN equals NaN)."""
    if list(a) != list(b):
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        if type(x) is not type(y) or x != y:
            return False
    return True


# ---- run lists ---------------------------------------------------------------------------------
def test_parse_grid_and_range():
    assert C.parse_grid("plant.dCL=-0.2:0.2:5") == ("plant.dCL", [-0.2, -0.1, 0.0, 0.1, 0.2])
    assert C.parse_grid("gndsc.ind_k1=1,2,3") == ("gndsc.ind_k1", [1, 2, 3])
    assert C.parse_grid("gndsc.design=1:2:2") == ("gndsc.design", [1, 2])
    assert C.parse_grid("plant.dT=0.1") == ("plant.dT", [0.1])
    assert C.parse_grid("gndsc.switching=true,false") == ("gndsc.switching", [True, False])
    assert C.parse_range("plant.h0=84500:85500") == ("plant.h0", (84500.0, 85500.0))
    for bad in ("dCL=1,2", "plant.dCL=1:2", "plant.dCL=0:1:0", "plant.dCL=0:1:2.5", "plant.dCL=a,b"):
        with pytest.raises(CosimError):
            C.parse_grid(bad)
    for bad in ("plant.h0=2:1", "plant.h0=1", "plant.h0=1:nan"):
        with pytest.raises(CosimError):
            C.parse_range(bad)


def test_grid_is_the_cartesian_product_with_fixed_values():
    cases = C.make_cases(grid={"plant.dCL": [-0.1, 0.1], "gndsc.design": [1, 2, 3]}, fixed={"plant.dT": 0.05})
    assert [c["run"] for c in cases] == list(range(6))
    assert [c["set"] for c in cases][:3] == [{"plant.dT": 0.05, "plant.dCL": -0.1, "gndsc.design": d} for d in (1, 2, 3)]
    assert {(c["set"]["plant.dCL"], c["set"]["gndsc.design"]) for c in cases} == {
        (a, b) for a in (-0.1, 0.1) for b in (1, 2, 3)}
    assert C.make_cases() == [{"run": 0, "set": {}}]  # nothing varied: one nominal run


def test_monte_carlo_is_seeded_and_within_bounds():
    a = C.make_cases(samples=200, seed=7, spread=0.2, ranges={"plant.h0": (84500.0, 85500.0)})
    assert a == C.make_cases(samples=200, seed=7, spread=0.2, ranges={"plant.h0": (84500.0, 85500.0)})
    assert a != C.make_cases(samples=200, seed=8, spread=0.2, ranges={"plant.h0": (84500.0, 85500.0)})
    assert len(a) == 200
    for c in a:
        assert list(c["set"]) == list(C.PERTURBATIONS) + ["plant.h0"]
        assert all(-0.2 <= c["set"][p] <= 0.2 for p in C.PERTURBATIONS)
        assert 84500.0 <= c["set"]["plant.h0"] <= 85500.0
    x = np.array([[c["set"][p] for p in C.PERTURBATIONS] for c in a])
    assert x.min() < -0.18 and x.max() > 0.18  # spread over the whole interval
    # the same draws as numpy's generator, in the documented order
    u = np.random.default_rng(7).random((200, 6))
    assert a[5]["set"]["plant.dCM"] == -0.2 + 0.4 * u[5, 2]
    # a grid with samples: every point gets the same draws
    g = C.make_cases(samples=3, seed=1, perturb=["plant.dCD"], grid={"plant.dCL": [-0.1, 0.1]})
    assert len(g) == 6
    assert [c["set"]["plant.dCD"] for c in g[:3]] == [c["set"]["plant.dCD"] for c in g[3:]]
    with pytest.raises(CosimError, match="both"):
        C.make_cases(samples=3, grid={"plant.dCL": [0.0, 0.1]})
    with pytest.raises(CosimError, match="both"):
        C.make_cases(samples=3, fixed={"plant.dT": 0.1})
    with pytest.raises(CosimError, match="--samples"):
        C.make_cases(ranges={"plant.h0": (1.0, 2.0)})
    with pytest.raises(CosimError, match="spread"):
        C.make_cases(samples=2, spread=1.5)


def test_back_at_one():
    t = np.arange(6) * 1.0
    assert C._back_at_one(t, np.ones(6)) == 0.0
    assert C._back_at_one(t, np.array([1, 0, 0.5, 1, 1, 1.0])) == 3.0
    assert math.isnan(C._back_at_one(t, np.array([1, 1, 1, 1, 1, 0.9])))


def test_typed_cases_checks_names_and_types(fmu_dir):
    cases = C.typed_cases([{"run": 0, "set": {"gndsc.design": 2.0, "plant.dCL": 1}}], fmu_dir, STOP, 0.01)
    assert cases[0]["set"] == {"gndsc.design": 2, "plant.dCL": 1.0}
    assert type(cases[0]["set"]["gndsc.design"]) is int and type(cases[0]["set"]["plant.dCL"]) is float
    with pytest.raises(CosimError, match="no variable"):
        C.typed_cases([{"run": 0, "set": {"plant.nope": 1.0}}], fmu_dir, STOP, 0.01)


# ---- runs --------------------------------------------------------------------------------------
def _cases(fmu_dir):
    cases = C.make_cases(samples=3, seed=11, spread=0.2, fixed={"gndsc.design": 2})
    # inside the declared min/max (the master checks those first) but impossible: the plant refuses
    cases.append({"run": 3, "set": {"plant.delta_e_min": 0.6}})
    cases.append({"run": 4, "set": {"plant.dCL": float("nan")}})
    return C.typed_cases(cases, fmu_dir, STOP, 0.01)


@pytest.fixture(scope="module")
def serial_rows(fmu_dir):
    return C.run_campaign(_cases(fmu_dir), fmu_dir, STOP, serial=True, settle=1.0)


def test_serial_rows(serial_rows):
    rows = serial_rows
    assert [r["run"] for r in rows] == [0, 1, 2, 3, 4]
    for r in rows[:3]:
        assert r["status"] == "ok" and r["bounded"] and r["failure"] == "" and r["t_end"] == STOP
        assert 0 < r["e_h_final"] < 100 and 0 < r["e_V_final"] < 10 and r["delta_e_peak"] > 0 and r["Phi_peak"] > 0
        assert r["e_h_max_settled"] >= r["e_h_final"]
        assert list(r)[:4] == ["run", "status", "attempts", "gndsc.design"]
    for r, text in ((rows[3], "delta_e_min = 0.6"), (rows[4], "dCL = nan")):
        assert r["status"] == "failed" and not r["bounded"] and r["failure"] == "fmu discard"
        assert text in r["reason"] and r["reason"].startswith("plant (HfvPlant.fmu): fmi2DoStep")
        assert r["t_end"] == 0.0 and math.isnan(r["e_h_final"])
    lines = C.summary_lines(rows)
    assert lines[0] == "5 runs: 3 completed, 3 bounded, 2 failed"
    assert lines[1].startswith("  fmu discard: 2 (runs 3, 4); e.g. run 3: plant (HfvPlant.fmu)")


@pytest.mark.slow
def test_dask_rows_equal_serial_rows(fmu_dir, serial_rows):
    """An existing scheduler (--scheduler): the FMUs are uploaded, every row equals the serial one."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        info = {}
        rows = C.run_campaign(_cases(fmu_dir), fmu_dir, STOP, scheduler=cluster.scheduler_address, settle=1.0,
                              info=info)
    assert info["workers"] == 2 and "allows 3 failures" in info["warning"]
    assert len(rows) == len(serial_rows)
    for a, b in zip(rows, serial_rows):
        assert same(a, b), (a, b)


def _die(case, attempt):
    """Test hook, runs in the worker: run 1 always kills its worker, run 2 only on its first attempt."""
    if case["run"] == 1 or (case["run"] == 2 and attempt == 1):
        os._exit(3)


@pytest.mark.slow
def test_killed_worker_loses_only_its_run(fmu_dir, serial_rows):
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the hook travels to the workers
    try:
        cases = _cases(fmu_dir)[:4]
        info = {}
        rows = C.run_campaign(cases, fmu_dir, STOP, workers=2, retries=1, settle=1.0, hook=_die, info=info)
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert info["scheduler"] == "local cluster, 2 workers"
    r = rows[1]
    assert r["status"] == "failed" and r["failure"] == "killed worker" and r["attempts"] == 2
    assert r["reason"].startswith("KilledWorker") and math.isnan(r["e_h_final"])
    assert rows[2]["attempts"] == 2 and rows[2]["status"] == "ok"  # retried on a fresh worker
    rows[2]["attempts"] = 1
    for k in (0, 2, 3):
        assert same(rows[k], serial_rows[k]), (rows[k], serial_rows[k])
    lines = C.summary_lines(rows)
    assert lines[0] == "4 runs: 2 completed, 2 bounded, 2 failed"
    assert any(ln.startswith("  killed worker: 1 (runs 1)") for ln in lines)
    assert os.path.basename(info["scratch"]).startswith("hfv-campaign-")
    assert not os.path.exists(info["scratch"]), "the campaign's extract folders were left behind"


# ---- output and CLI ----------------------------------------------------------------------------
def test_csv_round_trip_and_plot(serial_rows, tmp_path):
    path = C.write_csv(serial_rows, tmp_path / "c.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert header == C.columns_of(serial_rows)
    assert header[:3] == ["run", "status", "attempts"] and header[-len(C.METRICS):] == list(C.METRICS)
    back = C.read_csv(path)
    for a, b in zip(back, serial_rows):
        for k in header:
            x, y = a[k], b.get(k, math.nan)
            assert (x == y) or (isinstance(y, float) and math.isnan(y) and math.isnan(x)), (k, x, y)
    files = C.plot_campaign(serial_rows, tmp_path / "figs")
    assert [f.name for f in files] == ["campaign.png", "histograms.png"]
    assert all(f.stat().st_size > 10_000 for f in files)


def test_cli_campaign(capsys, fmu_dir, tmp_path):
    out = tmp_path / "camp"
    rc = main(["campaign", "--fmus", str(fmu_dir), "--grid", "plant.dCL=-0.1,0.1", "--grid", "gndsc.design=1:2:2",
               "--stop", "1", "--serial", "--out", str(out)])
    stdout, err = capsys.readouterr()
    assert rc == 0, err
    assert "4 runs, 0 to 1 s, step 0.01 s, serially" in err
    assert stdout.startswith("4 runs: 4 completed, 4 bounded, 0 failed")
    rows = C.read_csv(out / "campaign.csv")
    assert [(r["plant.dCL"], r["gndsc.design"]) for r in rows] == [(-0.1, 1), (-0.1, 2), (0.1, 1), (0.1, 2)]
    assert (out / "campaign.png").is_file() and (out / "histograms.png").is_file()
    for argv, text in ((["--grid", "plant.nope=1,2"], "no variable 'nope'"),
                       (["--samples", "2", "--grid", "plant.dCL=0,1"], "both --grid and sampled"),
                       (["--perturb", "dXX", "--samples", "1"], "--perturb dXX"),
                       (["--scheduler", "tcp://x:1", "--serial"], "cannot be combined")):
        rc = main(["campaign", "--fmus", str(fmu_dir), "--stop", "1", "--out", str(out)] + argv)
        _, err = capsys.readouterr()
        assert rc == 2
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("hfv-cosim campaign: error: ") and text in lines[0], err


# ---- on a cluster: worker check, code shipped, resume (the cluster itself: test_campaign_cluster) --
def test_worker_requirements_are_the_project_dependencies():
    """The packages a worker is checked for carry the pins of pyproject.toml's dependencies."""
    import tomllib
    from pathlib import Path

    import dask
    import distributed

    deps = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())["project"]["dependencies"]
    req = C.worker_requirements()
    assert req["dask"] == f"=={dask.__version__}" and req["distributed"] == f"=={distributed.__version__}"
    for name, spec in C.WORKER_PACKAGES.items():
        assert f"{name}{spec}" in deps, (name, spec, deps)
    assert "matplotlib" not in req and "lxml" not in req  # not needed on a worker
    line = C.worker_install_line()
    assert line.startswith("python%d.%d -m pip install " % sys.version_info[:2])
    assert f'"dask[distributed]=={dask.__version__}"' in line and '"fmpy==0.3.32"' in line


def test_worker_problem_is_one_line_naming_worker_package_and_install():
    from cosim.studies.runner import worker_problem

    req = {"numpy": ">=1.26", "fmpy": "==0.3.32"}
    here = "%d.%d" % sys.version_info[:2]
    facts = {"python": here + ".4", "executable": "/venv/bin/python", "host": "h",
             "packages": {"numpy": "2.0.1", "fmpy": "0.3.32"}}
    assert worker_problem("tcp://w:1", facts, req, "pip install it") is None
    other = dict(facts, python="3.9.18")
    assert worker_problem("tcp://w:1", other, req, "pip install it") == (
        f"Dask worker tcp://w:1 (/venv/bin/python) runs Python 3.9.18, this client {here}: start the workers "
        f"with Python {here}; install the runtime there: pip install it")
    lacking = dict(facts, packages={"numpy": "2.0.1", "fmpy": None})
    assert worker_problem("tcp://w:1", lacking, req, "pip install it") == (
        "Dask worker tcp://w:1 (/venv/bin/python) lacks fmpy==0.3.32; install the runtime there: pip install it")
    old = dict(facts, packages={"numpy": "1.24.0", "fmpy": "0.3.32"})
    assert "has numpy 1.24.0, expected numpy>=1.26;" in worker_problem("tcp://w:1", old, req, "pip install it")
    text = worker_problem("tcp://w:1", OSError("gone"), req, "")
    assert text == "Dask worker tcp://w:1: the check failed (OSError: gone)"


def test_project_code_zip_has_the_packages_and_their_data():
    import zipfile

    from cosim.studies.runner import zip_packages

    z = zip_packages(C.project_packages())
    assert z == zip_packages(C.project_packages())  # named by content
    names = zipfile.ZipFile(z).namelist()
    assert "cosim/data/SystemStructure.ssd" in names and "cosim/studies/campaign.py" in names
    assert "fmus/hfv_plant/model.py" in names and "fmus/common/slave.py" in names
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc") or not n.startswith(("cosim/", "fmus/"))]


def _serial(fmu_dir, out, *argv):
    return main(["campaign", "--fmus", str(fmu_dir), "--stop", "1", "--serial", "--no-plot", "--quiet",
                 "--out", str(out), "--grid", "plant.dCL=-0.1,0,0.1", "--grid", "gndsc.design=1,2", *argv])


def test_resume_keeps_the_rows_done_and_gives_the_uninterrupted_csv(capsys, fmu_dir, tmp_path):
    assert _serial(fmu_dir, tmp_path / "full") == 0
    full = (tmp_path / "full" / "campaign.csv").read_text()
    lines = full.splitlines(keepends=True)
    assert len(lines) == 7
    # interrupted: header, runs 4 and 1 done (in arrival order), run 2 cut short by the kill
    part = tmp_path / "part"
    part.mkdir()
    (part / "campaign.csv").write_text(lines[0] + lines[5] + lines[2] + lines[3][:25])
    capsys.readouterr()
    assert _serial(fmu_dir, part, "--resume") == 0
    err = capsys.readouterr().err
    assert f"6 runs (2 already in {part / 'campaign.csv'}, 4 to run)" in err
    assert (part / "campaign.csv").read_text() == full
    # again: nothing to run, the same file
    assert _serial(fmu_dir, part, "--resume") == 0
    assert "nothing to run" in capsys.readouterr().err
    assert (part / "campaign.csv").read_text() == full
    # --resume without a CSV: the whole campaign
    assert _serial(fmu_dir, tmp_path / "none", "--resume") == 0
    assert (tmp_path / "none" / "campaign.csv").read_text() == full


def test_resume_refuses_another_campaigns_csv(capsys, fmu_dir, tmp_path):
    assert _serial(fmu_dir, tmp_path) == 0
    capsys.readouterr()
    for argv, text in ((["--set", "plant.dT=0.1"], "has other columns than this campaign"),
                       (["--grid", "gndsc.ind_k1=1"], "has other columns than this campaign")):
        rc = main(["campaign", "--fmus", str(fmu_dir), "--stop", "1", "--serial", "--no-plot", "--out", str(tmp_path),
                   "--resume", "--grid", "plant.dCL=-0.1,0,0.1", "--grid", "gndsc.design=1,2", *argv])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and err[0].startswith("hfv-cosim campaign: error: --resume: "), err
        assert text in err[0]
    rc = main(["campaign", "--fmus", str(fmu_dir), "--stop", "1", "--serial", "--no-plot", "--out", str(tmp_path),
               "--resume", "--grid", "plant.dCL=-0.2,0,0.1", "--grid", "gndsc.design=1,2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "line 2: run 0 has plant.dCL = -0.1, this campaign's run 0 has -0.2" in err[0]
    rc = main(["campaign", "--fmus", str(fmu_dir), "--stop", "2", "--serial", "--no-plot", "--out", str(tmp_path),
               "--resume", "--grid", "plant.dCL=-0.1,0,0.1", "--grid", "gndsc.design=1,2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "line 2: run 0 ran to t = 1.0 s, this campaign to --stop 2 s" in err[0]


def test_worker_timeout_must_be_positive(capsys, fmu_dir, tmp_path):
    rc = main(["campaign", "--fmus", str(fmu_dir), "--stop", "1", "--out", str(tmp_path), "--worker-timeout", "0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == ["hfv-cosim campaign: error: --worker-timeout 0: expected a number of seconds > 0"]
