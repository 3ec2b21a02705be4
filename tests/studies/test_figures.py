"""The figures show the data: what is plotted, read back from the matplotlib objects, against the CSV.

The plotting functions close each figure after saving it; ``figures`` keeps them open (plt.close is
replaced for the test) so that the Line2D / scatter data can be compared with the written CSV files.
"""

import numpy as np
import pytest

from cosim.studies import campaign_report as C
from cosim.cli import main
from cosim.studies.plots import FIGURES
from cosim.recorder import read_csv


@pytest.fixture
def figures(monkeypatch):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.close("all")
    monkeypatch.setattr(plt, "close", lambda *a, **k: None)
    yield lambda: [plt.figure(n) for n in plt.get_fignums()]
    for n in plt.get_fignums():
        matplotlib.pyplot.figure(n).clear()
    monkeypatch.undo()
    plt.close("all")


@pytest.mark.parametrize("design", ["indirect", "direct"])
def test_run_figures_plot_the_csv(capsys, fmu_dir, tmp_path, figures, design):
    """`hfv-cosim run --plots`: every curve of every figure is its CSV column (times the figure's
    scale, e.g. rad -> deg) against the CSV time, with the label of cosim.studies.plots.FIGURES; a panel of
    the other design's estimates (all zero) is left out."""
    out = tmp_path / "r.csv"
    rc = main(["run", "--fmus", str(fmu_dir), "--design", design, "--stop", "2", "--out", str(out),
               "--plots", str(tmp_path / "figs"), "--quiet"])
    _, err = capsys.readouterr()
    assert rc == 0, err
    cols, data = read_csv(out)
    col = {c: k for k, c in enumerate(cols)}
    figs = {f._suptitle.get_text().split(" - ")[0]: f for f in figures()}
    assert len(figs) == 7
    n_curves = 0
    for fname, (title, panels) in FIGURES.items():
        fig = figs[title]
        axes = fig.get_axes()
        shown = [p for p in panels if any(np.any(data[:, col[c]] != 0) for c, _, _ in p[1] if c in col)]
        assert [ax.get_ylabel() for ax in axes] == [yl for yl, _ in shown], fname
        for ax, (ylabel, curves) in zip(axes, shown):
            lines = ax.get_lines()
            assert [ln.get_label() for ln in lines] == [lab for c, lab, _ in curves if c in col]
            for ln, (c, label, scale) in zip(lines, [cv for cv in curves if cv[0] in col]):
                np.testing.assert_array_equal(ln.get_xdata(), data[:, col["time"]])
                np.testing.assert_allclose(ln.get_ydata(), data[:, col[c]] * scale, rtol=1e-15, atol=0)
                n_curves += 1
    assert n_curves >= 14
    # the other design's estimates are all zero and their panels are not drawn
    weights = [ax.get_ylabel() for ax in figs[FIGURES["weights.png"][0]].get_axes()]
    hidden = ("vartheta1", "vartheta3") if design == "indirect" else ("Wg1_hat", "Wg3_hat")
    assert not any(h in weights for h in hidden) and "||W||" in weights


def test_campaign_figures_plot_the_csv(capsys, fmu_dir, tmp_path, figures):
    """`hfv-cosim campaign`: the scatter points of campaign.png are (parameter, metric) of the CSV
    rows, per panel; the histograms count every completed run."""
    out = tmp_path / "camp"
    rc = main(["campaign", "--fmus", str(fmu_dir), "--grid", "plant.dCL=-0.1,0.1", "--grid", "plant.dCD=0,0.2",
               "--stop", "1", "--serial", "--out", str(out), "--quiet"])
    _, err = capsys.readouterr()
    assert rc == 0, err
    rows = C.read_csv(out / "campaign.csv")
    figs = {f._suptitle.get_text().split(":")[0]: f for f in figures()}
    camp = figs["Campaign"].get_axes()
    params = ["plant.dCL", "plant.dCD"]
    metrics = ["e_h_final", "e_h_max_settled", "e_V_final"]
    assert len(camp) == len(params) * len(metrics)
    for i, m in enumerate(metrics):
        for j, p in enumerate(params):
            ax = camp[i * len(params) + j]
            pts = np.vstack([c.get_offsets() for c in ax.collections])
            want = sorted((float(r[p]), float(r[m])) for r in rows)
            assert sorted(map(tuple, pts)) == want, (m, p)
    hist = figs["Completed runs"].get_axes()
    for ax in hist:
        assert sum(patch.get_height() for patch in ax.patches) == len(rows)


def test_sensitivity_figure_plots_the_ladder(fmu_dir, tmp_path, figures):
    """The sensitivity plot: each ladder's curve is (step in ms, max error) of its non-reference rows,
    the numbers written to the CSV."""
    from cosim.studies import sensitivity as S
    lads = S.sensitivity("direct", fmu_dir=fmu_dir, steps=[0.005, 0.01, 0.02], stop=1.0, kinds=["communication"])
    S.plot(lads, tmp_path / "s.png")
    (fig,) = figures()
    com = lads[0]
    for ax, (name, *_rest) in zip(fig.get_axes(), S.VARIABLES):
        (ln,) = [ln for ln in ax.get_lines() if ln.get_label() == com.label]
        np.testing.assert_allclose(ln.get_xdata(), np.array(com.values[1:]) * 1e3, rtol=1e-15)
        np.testing.assert_array_equal(ln.get_ydata(), [row[f"{name}_max"] for row in com.rows[1:]])
