"""hfv-cosim run / export-ssp: options, summary, figures, and one-line errors with non-zero exits."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.cli import main
from cosim.recorder import read_csv
from mock_fmus.build import build_mocks, write_system

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def mocks(tmp_path_factory):
    return build_mocks(tmp_path_factory.getbasetemp() / "mock_fmus")


def run_cli(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def one_line_error(err, prefix="hfv-cosim run: error: "):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith(prefix)]
    assert len(errors) == 1, err
    assert "Traceback" not in err
    return errors[0]


def test_run_prints_summary_and_writes_csv(capsys, fmu_dir, tmp_path):
    out = tmp_path / "r.csv"
    rc, stdout, err = run_cli(capsys, "run", "--fmus", str(fmu_dir), "--stop", "1", "--out", str(out))
    assert rc == 0, err
    assert "indirect design, 0 to 1 s, step 0.01 s, scheme dependency" in err
    for text in ("altitude: h = ", "e_h = h - h_r", "velocity: V = ", "delta_e in [", "Phi in [", "m1 ", "m3 "):
        assert text in stdout
    cols, data = read_csv(out)
    assert cols[0] == "time" and "plant.h" in cols and "gndsc.m1" in cols and data.shape[0] == 101


def test_run_options(capsys, fmu_dir, tmp_path):
    out = tmp_path / "o.csv"
    rc, stdout, err = run_cli(capsys, "run", "--fmus", str(fmu_dir), "--design", "direct", "--no-switching",
                              "--stop", "0.4", "--step", "0.005", "--fmu-step", "gndsc=0.01", "--scheme",
                              "gauss-seidel", "--order", "plant,gndsc,pid", "--set", "plant.dCL=0.1",
                              "--set", "pid.V_cmd=8000", "--record", "plant.h,gndsc.delta_e", "--record", "pid.*",
                              "--output-interval", "0.02", "--out", str(out), "--quiet")
    assert rc == 0, err
    assert "direct design, no switching, 0 to 0.4 s, step 0.005 s, scheme gauss-seidel, gndsc every 0.01 s" in err
    cols, data = read_csv(out)
    assert cols == ["time", "plant.h", "gndsc.delta_e", "pid.Phi", "pid.V_r", "pid.e_V"]
    assert list(data[:, 0]) == pytest.approx(np.arange(21) * 0.02, abs=1e-12)
    rc, _, err = run_cli(capsys, "run", "--fmus", str(fmu_dir), "--stop", "0.2", "--scheme", "jacobi",
                         "--out", str(out))
    assert rc == 0, err


def test_plots(capsys, fmu_dir, tmp_path):
    rc, _, err = run_cli(capsys, "run", "--fmus", str(fmu_dir), "--stop", "0.5", "--out", str(tmp_path / "p.csv"),
                         "--plots", str(tmp_path / "figs"))
    assert rc == 0, err
    names = sorted(p.name for p in (tmp_path / "figs").glob("*.png"))
    assert names == ["altitude.png", "inputs.png", "robust.png", "states.png", "switching.png", "velocity.png",
                     "weights.png"]
    assert all((tmp_path / "figs" / n).stat().st_size > 10_000 for n in names)


def test_export_ssp_and_run_it(capsys, fmu_dir, tmp_path):
    ssp = tmp_path / "x.ssp"
    rc, stdout, err = run_cli(capsys, "export-ssp", str(ssp), "--fmus", str(fmu_dir), "--design", "direct",
                              "--stop", "0.3", "--fmu-step", "gndsc=0.02")
    assert rc == 0, err
    assert "3 components, 8 connections" in stdout
    import zipfile
    with zipfile.ZipFile(ssp) as z:
        names = set(z.namelist())
        ssd = z.read("SystemStructure.ssd").decode()
    assert {"SystemStructure.ssd", "resources/HfvPlant.fmu", "resources/GndscController.fmu",
            "resources/VelocityPid.fmu"} <= names
    assert 'baseStepSize="0.01"' in ssd and 'osp:StepSizeHint value="0.02"' in ssd
    assert '<ssv:Parameter name="design">' in ssd and '<ssv:Integer value="2"' in ssd
    assert '<ssd:Connector name="delta_e" kind="output">' in ssd
    rc, stdout, err = run_cli(capsys, "run", "--system", str(ssp), "--out", str(tmp_path / "s.csv"))
    assert rc == 0, err
    assert "direct design, 0 to 0.3 s" in err and "gndsc every 0.02 s" in err


def test_fmu_dir_without_the_fmus_is_a_one_line_error(capsys, fmu_dir, tmp_path):
    """--fmus DIR lacking FMUs names each missing file and the command that builds them; nothing is built."""
    d = tmp_path / "fmus"
    d.mkdir()
    (d / "HfvPlant.fmu").write_bytes((fmu_dir / "HfvPlant.fmu").read_bytes())
    rc, _, err = run_cli(capsys, "run", "--fmus", str(d), "--stop", "0.05", "--out", str(tmp_path / "b.csv"))
    assert rc == 2
    line = one_line_error(err)
    assert "GndscController.fmu, VelocityPid.fmu" in line and "HfvPlant.fmu" not in line.split("lacks")[1]
    assert f"hfv-cosim build --out {d}" in line
    assert sorted(p.name for p in d.iterdir()) == ["HfvPlant.fmu"]


@pytest.mark.parametrize("command", ["run", "export-ssp", "describe", "sensitivity", "campaign"])
def test_every_command_refuses_an_fmu_dir_without_the_fmus(capsys, tmp_path, command):
    d = tmp_path / "nothing"
    d.mkdir()
    argv = [command] + (["x.ssp"] if command == "export-ssp" else []) + ["--fmus", str(d)]
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2
    line = one_line_error(err, prefix=f"hfv-cosim {command}: error: ")
    assert "GndscController.fmu, HfvPlant.fmu, VelocityPid.fmu" in line and f"hfv-cosim build --out {d}" in line
    assert list(d.iterdir()) == []


@pytest.mark.parametrize("argv, msg", [
    (["--set", "gndsc.nope=1"], "--set gndsc.nope=1: instance 'gndsc' has no variable 'nope'"),
    (["--set", "ctrl.k=1"], "--set ctrl.k=1: unknown instance 'ctrl'"),
    (["--set", "gndsc.V=1"], "gndsc.V is connected to plant.V: its value comes from the connection"),
    (["--set", "plant.V=1"], "plant.V is an output: only parameters and inputs take a start value"),
    (["--step", "0"], "base step 0.0 s: expected a finite value > 0"),
    (["--step", "-0.01"], "base step -0.01 s: expected a finite value > 0"),
    (["--fmu-step", "gndsc=0.015"], "step of gndsc = 0.015 s is not a whole multiple of the base step 0.01 s"),
    (["--fmu-step", "nobody=0.02"], "step given for unknown instance 'nobody'"),
    (["--fmu-step", "gndsc"], "--fmu-step gndsc: expected INSTANCE=VALUE"),
    (["--stop", "-1"], "stop time -1.0 s is not after the start time 0.0 s"),
    (["--start", "2", "--stop", "1"], "stop time 1.0 s is not after the start time 2.0 s"),
    (["--stop", "1.005", "--step", "0.01"], "is not a whole number of base steps"),
    (["--system", "/nonexistent/x.ssd"], "no such file"),
    (["--record", "plant.nothing"], "--record plant.nothing: matches no output"),
    (["--order", "plant,gndsc"], "order plant,gndsc: expected each of plant, gndsc, pid once"),
])
def test_user_errors_one_line_exit_2(capsys, fmu_dir, tmp_path, argv, msg):
    rc, _, err = run_cli(capsys, "run", "--fmus", str(fmu_dir), "--stop", "0.1", "--out", str(tmp_path / "e.csv"),
                         *argv)
    assert rc == 2
    assert msg in one_line_error(err)


def test_missing_and_corrupt_fmu_exit_2(capsys, tmp_path):
    d = tmp_path / "fmus"
    d.mkdir()
    (d / "HfvPlant.fmu").write_bytes(b"garbage")
    rc, _, err = run_cli(capsys, "run", "--fmus", str(d), "--stop", "0.1")
    assert rc == 2
    assert "plant: FMU file" in one_line_error(err) and "HfvPlant.fmu is corrupt" in err
    ssd = write_system(tmp_path / "m.ssd", {"plant": tmp_path / "Gone.fmu"}, [])
    rc, _, err = run_cli(capsys, "run", "--system", str(ssd), "--stop", "0.1")
    assert rc == 2 and "Gone.fmu not found" in one_line_error(err)


def test_output_connected_to_output_exit_2(capsys, mocks, tmp_path):
    ssd = write_system(tmp_path / "c.ssd", {"a": mocks / "MockIntegrator.fmu", "b": mocks / "MockGain.fmu"},
                       ["a.x -> b.y"])
    rc, _, err = run_cli(capsys, "run", "--system", str(ssd), "--stop", "0.1")
    assert rc == 2 and "b.y is an output: an output cannot be connected to an output" in one_line_error(err)


def test_fmu_discard_exit_1_keeps_rows(capsys, mocks, tmp_path):
    ssd = write_system(tmp_path / "f.ssd", {"src": mocks / "MockSource.fmu"}, [], stop=1.0, step=0.1)
    out = tmp_path / "f.csv"
    rc, _, err = run_cli(capsys, "run", "--system", str(ssd), "--set", "src.fail_at=0.25", "--out", str(out))
    assert rc == 1
    line = one_line_error(err)
    assert "src (MockSource.fmu): fmi2DoStep" in line and "at t = 0.3 s returned discard" in line
    cols, data = read_csv(out)
    assert list(data[:, 0]) == pytest.approx([0.0, 0.1, 0.2, 0.3])


def test_non_finite_exit_1_keeps_rows(capsys, mocks, tmp_path):
    ssd = write_system(tmp_path / "n.ssd", {"nan": mocks / "MockNan.fmu"}, [], stop=1.0, step=0.1)
    out = tmp_path / "n.csv"
    rc, _, err = run_cli(capsys, "run", "--system", str(ssd), "--set", "nan.t_nan=0.5", "--out", str(out))
    assert rc == 1
    assert "non-finite value nan.y = nan at t = 0.5 s" in one_line_error(err)
    assert read_csv(out)[1].shape[0] == 5


def test_fmu_error_from_a_bad_parameter_exit_1(capsys, fmu_dir, tmp_path):
    # each value inside its declared min/max (the master checks those before running: exit 2), the
    # pair impossible (r_i1 < r_i2 is the FMU's own check, at the first doStep)
    rc, _, err = run_cli(capsys, "run", "--fmus", str(fmu_dir), "--stop", "0.1", "--set", "gndsc.r_i1=0.95",
                         "--set", "gndsc.r_i2=0.9", "--out", str(tmp_path / "x.csv"))
    assert rc == 1
    line = one_line_error(err)
    assert "gndsc (GndscController.fmu)" in line and "at t = 0 s returned discard" in line and "r_i1" in line


def test_failed_run_prints_its_error_last_and_no_summary(capsys, fmu_dir, tmp_path):
    """A run that fails at t = 0 has nothing to summarize: stdout stays empty, the error is the last line.
    (r_i1 > r_i2 is within each variable's declared range: the FMU refuses it at its first doStep.)"""
    rc, out, err = run_cli(capsys, "run", "--fmus", str(fmu_dir), "--stop", "0.1", "--set", "gndsc.r_i1=2",
                           "--out", str(tmp_path / "x.csv"))
    assert rc == 1
    assert out == ""
    assert err.strip().splitlines()[-1].startswith("hfv-cosim run: error: gndsc (GndscController.fmu)")


def test_help_lists_every_command_with_its_purpose(capsys):
    from cosim.cli import make_parser

    parser = make_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for name, action in zip(sub.choices, sub._choices_actions):
        assert action.help, name
        assert f"{name} {' '.join(action.help.split())}" in text
    assert set(sub.choices) >= {"build", "run", "export-ssp", "describe", "sensitivity", "campaign"}


def test_subprocess_no_traceback_for_user_mistakes(tmp_path):
    p = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--set", "gndsc.nope=1", "--fmus", "/nonexistent"],
                       cwd=tmp_path, capture_output=True, text=True, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin"})
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    p = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--scheme", "euler"], cwd=tmp_path,
                       capture_output=True, text=True, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin"})
    assert p.returncode == 2 and "invalid choice: 'euler'" in p.stderr


@pytest.mark.slow
def test_nominal_scenario_100s_with_figures(capsys, fmu_dir, tmp_path):
    """`hfv-cosim run` with no scenario options: indirect design, 100 s, 10 ms, dependency order."""
    out = tmp_path / "nominal.csv"
    rc, stdout, err = run_cli(capsys, "run", "--fmus", str(fmu_dir), "--out", str(out), "--plots",
                              str(tmp_path / "figs"))
    assert rc == 0, err
    assert "indirect design, 0 to 100 s, step 0.01 s, scheme dependency" in err
    assert stdout.startswith("t = 100 s")
    cols, data = read_csv(out)
    assert data.shape[0] == 10001 and data[-1, 0] == 100.0
    final = dict(zip(cols, data[-1]))
    # measured e_h(100 s) = -2.9e-5 ft, e_V(100 s) = 0.214 ft/s (the same bits as the in-process
    # maths); bounds 1e-3 ft (30x: a frozen NN leaves -2.4e-3 ft) and 0.3 ft/s (1.4x)
    assert abs(final["gndsc.e_h"]) < 1e-3 and abs(final["pid.e_V"]) < 0.3
    assert len(list((tmp_path / "figs").glob("*.png"))) == 7


def test_summary_reports_when_m_came_back_to_one():
    """The summary's switching times follow the paper's sense: the time from which m stays at 1."""
    from cosim.studies.summary import SummaryObserver

    obs = SummaryObserver()
    obs.start(["gndsc.m1", "gndsc.m3"])
    m1 = [1.0, 0.5, 0.0, 0.2, 1.0, 0.9995, 1.0]   # drops, comes back at t = 4
    m3 = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]      # never drops
    for t, row in enumerate(zip(m1, m3)):
        obs.observe(float(t), list(row))
    text = "\n".join(obs.lines())
    assert "m1 back at 1 (>= 0.999 from then on) at t = 4 s" in text
    assert "m3 stayed at 1 throughout" in text
    obs.observe(7.0, [0.5, 1.0])
    assert "m1 is below 1 at the end of the run" in "\n".join(obs.lines())
