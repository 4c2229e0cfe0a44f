"""Figures (matplotlib, Agg): path-following runs and baseline overlays, NED axes.

NED plots put east (y) on the horizontal axis and north (x) on the vertical axis, so a
path heading north points up, as on a chart.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from usv_marl.rewards import DEG  # noqa: E402


def _path_line(ax, start, end, **kw):
    ax.plot([start[1], end[1]], [start[0], end[0]], "k--", lw=1, **kw)


def _ned_axes(ax, title: str) -> None:
    ax.set_xlabel("y east (m)"), ax.set_ylabel("x north (m)"), ax.set_aspect("equal", "datalim")
    ax.set_title(title), ax.legend()


def plot_pf_run(s: dict, start, end, path: str | Path, title: str = "") -> Path:
    """A 2x3 summary of one path-following run: trajectory, y_e, psi_e, u, r, tau and |W|."""
    t = s["t"]
    fig, ax = plt.subplots(2, 3, figsize=(14, 7.5))
    a = ax[0, 0]
    _path_line(a, start, end, label="path")
    a.plot(s["y"], s["x"], label="vessel")
    _ned_axes(a, "trajectory (NED)")
    ax[0, 1].plot(t, s["y_e"]), ax[0, 1].axhline(0, color="k", lw=0.5)
    ax[0, 1].set_title("cross-track error y_e (m)")
    ax[0, 2].plot(t, s["psi_e"] * DEG), ax[0, 2].set_title("heading error psi_e (deg)")
    ax[1, 0].plot(t, s["u_d"], "--", label="u_d"), ax[1, 0].plot(t, s["u"], label="u")
    ax[1, 0].plot(t, s["r_d"], "--", label="r_d"), ax[1, 0].plot(t, s["r"], label="r")
    ax[1, 0].legend(), ax[1, 0].set_title("surge speed (m/s) and yaw rate (rad/s)")
    ax[1, 1].plot(t, s["tau_u"], label="tau_u (N)"), ax[1, 1].plot(t, s["tau_r"], label="tau_r (N m)")
    ax[1, 1].legend(), ax[1, 1].set_title("applied inputs delta(tau)")
    if bool(s.get("has_weights", False)):
        ax[1, 2].plot(t, s["W1_norm"], label="|W1|"), ax[1, 2].plot(t, s["W3_norm"], label="|W3|")
        ax[1, 2].legend()
    ax[1, 2].set_title("RBF weight norms")
    for a in ax.flat[1:]:
        a.set_xlabel("t (s)"), a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_overlay(runs: dict[str, dict], start, end, path: str | Path, title: str = "") -> Path:
    """Trajectories and y_e(t) of several laws on one scenario."""
    fig, ax = plt.subplots(1, 2, figsize=(13, 5))
    _path_line(ax[0], start, end)
    for name, s in runs.items():
        ax[0].plot(s["y"], s["x"], label=name)
        ax[1].plot(s["t"], s["y_e"], label=name)
    _ned_axes(ax[0], "trajectories (NED)")
    ax[1].axhline(0, color="k", lw=0.5), ax[1].set_xlabel("t (s)"), ax[1].set_ylabel("y_e (m)")
    ax[1].set_title("cross-track error"), ax[1].legend(), ax[1].grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
