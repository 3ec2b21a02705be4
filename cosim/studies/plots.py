"""PNG figures of a recorded run, of the kinds of Figs. 3-8 of Xu, Yang, Pan (TNNLS 2015).

Each figure is drawn from the columns it needs; one whose columns were not recorded is skipped.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Sequence, Tuple

import numpy as np

# figure file -> (title, [(panel y-label, [(column, label, scale)])])
FIGURES: Dict[str, Tuple[str, List[Tuple[str, List[Tuple[str, str, float]]]]]] = {
    "altitude.png": ("Altitude tracking", [
        ("h [ft]", [("gndsc.h_r", "reference h_r", 1.0), ("plant.h", "h", 1.0)]),
        ("e_h [ft]", [("gndsc.e_h", "e_h = h - h_r", 1.0)])]),
    "velocity.png": ("Velocity tracking", [
        ("V [ft/s]", [("pid.V_r", "reference V_r", 1.0), ("plant.V", "V", 1.0)]),
        ("e_V [ft/s]", [("pid.e_V", "e_V = V_r - V", 1.0)])]),
    "states.png": ("Attitude states", [
        ("gamma [deg]", [("plant.gamma", "gamma", np.degrees(1.0)), ("gndsc.gamma_d", "gamma_d", np.degrees(1.0))]),
        ("theta [deg]", [("plant.theta", "theta", np.degrees(1.0)), ("gndsc.x2d", "x2d", np.degrees(1.0))]),
        ("q [deg/s]", [("plant.q", "q", np.degrees(1.0)), ("gndsc.x3d", "x3d", np.degrees(1.0))]),
        ("alpha [deg]", [("plant.alpha", "alpha", np.degrees(1.0))])]),
    "inputs.png": ("Control inputs", [
        ("delta_e [deg]", [("gndsc.delta_e", "delta_e", np.degrees(1.0))]),
        ("Phi [1]", [("pid.Phi", "Phi", 1.0)])]),
    "switching.png": ("Switching signals", [
        ("m [1]", [("gndsc.m1", "m1", 1.0), ("gndsc.m3", "m3", 1.0)])]),
    "weights.png": ("NN weight norms and estimates", [
        ("||W||", [("gndsc.norm_w1", "||W1||", 1.0), ("gndsc.norm_w3", "||W3||", 1.0)]),
        ("Wg1_hat", [("gndsc.Wg1_hat", "Wg1_hat (indirect)", 1.0)]),
        ("Wg3_hat", [("gndsc.Wg3_hat", "Wg3_hat (indirect)", 1.0)]),
        ("vartheta1", [("gndsc.vartheta1", "vartheta1 (direct)", 1.0)]),
        ("vartheta3", [("gndsc.vartheta3", "vartheta3 (direct)", 1.0)])]),
    "robust.png": ("Robust terms", [
        ("u1r", [("gndsc.u1r", "u1r", 1.0)]),
        ("u3r", [("gndsc.u3r", "u3r", 1.0)])]),
}


def plot_result(columns: Sequence[str], data: np.ndarray, out_dir: Path | str, title: str = "") -> List[Path]:
    """Write the figures whose columns exist (and are not all zero) into ``out_dir``; return the files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cols = {c: k for k, c in enumerate(columns)}
    t = data[:, cols["time"]] if "time" in cols else data[:, 0]
    written = []
    for fname, (ftitle, panels) in FIGURES.items():
        shown = [(yl, [c for c in curves if c[0] in cols]) for yl, curves in panels]
        # a panel whose curves are all zero (e.g. the other design's estimates) is left out
        shown = [(yl, curves) for yl, curves in shown if curves and
                 any(np.any(data[:, cols[c[0]]] != 0) for c in curves)]
        if not shown:
            continue
        fig, axes = plt.subplots(len(shown), 1, figsize=(7, 1.9 + 1.9 * len(shown)), sharex=True, squeeze=False)
        for ax, (ylabel, curves) in zip(axes[:, 0], shown):
            for col, label, scale in curves:
                ax.plot(t, data[:, cols[col]] * scale, label=label)
            ax.set_ylabel(ylabel)
            ax.grid(True, alpha=0.3)
            ax.legend(loc="best", fontsize="small")
        axes[-1, 0].set_xlabel("time [s]")
        fig.suptitle(f"{ftitle}{' - ' + title if title else ''}")
        fig.tight_layout()
        path = out_dir / fname
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def plot_csv(csv: Path | str, out_dir: Path | str, title: str = "") -> List[Path]:
    from cosim.recorder import read_csv

    columns, data = read_csv(csv)
    return plot_result(columns, data, out_dir, title)
