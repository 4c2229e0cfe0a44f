"""Figures (matplotlib, Agg): path-following runs and baseline overlays, NED axes.

NED plots put east (y) on the horizontal axis and north (x) on the vertical axis, so a
path heading north points up, as on a chart.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from usv_marl.rewards import DEG


def _path_line(ax, start, end, **kw):
    ax.plot([start[1], end[1]], [start[0], end[0]], "k--", lw=1, **kw)


def _ned_axes(ax, title: str) -> None:
    ax.set_xlabel("y east (m)"), ax.set_ylabel("x north (m)"), ax.set_aspect("equal", "datalim")
    ax.set_title(title), ax.legend()


def plot_pf_run(s: dict, start, end, path: str | Path, title: str = "") -> Path:
    """A 2x3 summary of one path-following run: trajectory, y_e, psi_e, u, r, tau and |W|."""
    return plot_route_run(s, [list(start), list(end)], None, path, title)


def plot_route_run(
    s: dict, waypoints, radius: float | None, path: str | Path, title: str = ""
) -> Path:
    """``plot_pf_run`` for a run along a waypoint route: the route with its acceptance circles
    (radius R, m) and the track, and the errors of the leg in force, with the leg switches
    marked (dotted lines)."""
    import numpy as np

    t = s["t"]
    fig, ax = plt.subplots(2, 3, figsize=(14, 7.5))
    a = ax[0, 0]
    wp = np.asarray(waypoints, dtype=float)
    a.plot(wp[:, 1], wp[:, 0], "k--", lw=1, label="route" if len(wp) > 2 else "path")
    if radius is not None:
        a.plot(wp[1:, 1], wp[1:, 0], "k.", ms=4)
        for x, y in wp[1:]:
            a.add_patch(plt.Circle((y, x), radius, fill=False, ec="0.5", lw=0.6))
    a.plot(s["y"], s["x"], label="vessel")
    _ned_axes(a, "trajectory (NED)")
    ax[0, 1].plot(t, s["y_e"]), ax[0, 1].axhline(0, color="k", lw=0.5)
    ax[0, 1].set_title(
        "cross-track error y_e (m)" + (" of the leg in force" if len(wp) > 2 else "")
    )
    ax[0, 2].plot(t, s["psi_e"] * DEG), ax[0, 2].set_title("heading error psi_e (deg)")
    ax[1, 0].plot(t, s["u_d"], "--", label="u_d"), ax[1, 0].plot(t, s["u"], label="u")
    ax[1, 0].plot(t, s["r_d"], "--", label="r_d"), ax[1, 0].plot(t, s["r"], label="r")
    ax[1, 0].legend(), ax[1, 0].set_title("surge speed (m/s) and yaw rate (rad/s)")
    (
        ax[1, 1].plot(t, s["tau_u"], label="tau_u (N)"),
        ax[1, 1].plot(t, s["tau_r"], label="tau_r (N m)"),
    )
    ax[1, 1].legend(), ax[1, 1].set_title("applied inputs delta(tau)")
    if bool(s.get("has_weights", False)):
        ax[1, 2].plot(t, s["W1_norm"], label="|W1|"), ax[1, 2].plot(t, s["W3_norm"], label="|W3|")
        ax[1, 2].legend()
    ax[1, 2].set_title("RBF weight norms")
    if "leg" in s and len(wp) > 2:
        for k in np.nonzero(np.diff(s["leg"]))[0]:
            for a in (ax[0, 1], ax[0, 2]):
                a.axvline(t[k + 1], color="0.5", ls=":", lw=0.8)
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


def pf_trajectory_figure(s: dict, start, end, title: str = ""):
    """The dashboard's path-following figure: one large trajectory with the path, the start and
    the vessel's pose every 10 s (a matplotlib Figure; the caller closes it)."""
    fig, ax = plt.subplots(figsize=(8, 6), dpi=80)
    _path_line(ax, start, end, label="path")
    ax.plot(s["y"], s["x"], lw=1.8, label="vessel")
    ax.plot(s["y"][0], s["x"][0], "o", color="C0", label="start")
    every = (
        max(1, int(round(10.0 / max(float(s["t"][1] - s["t"][0]), 1e-9)))) if len(s["t"]) > 1 else 1
    )
    for k in range(0, len(s["t"]), every):
        ax.annotate(
            f"{s['t'][k]:.0f} s",
            (s["y"][k], s["x"][k]),
            textcoords="offset points",
            xytext=(5, -10),
            fontsize=8,
        )
        ax.plot(s["y"][k], s["x"][k], ".", color="C0")
    ax.grid(alpha=0.3)
    _ned_axes(ax, title)
    fig.tight_layout()
    return fig


def formation_figure(s: dict, title: str = ""):
    """The dashboard's formation figure: every vehicle's track, and alpha_e per follower with
    the +-1 deg band (a matplotlib Figure; the caller closes it)."""
    N = s["alpha_e"].shape[1]
    names = ["leader"] + [f"follower_{i}" for i in range(N)]
    fig, ax = plt.subplots(1, 2, figsize=(12, 5), dpi=80, gridspec_kw={"width_ratios": [1, 1.3]})
    for i, n in enumerate(names):
        ax[0].plot(s["y"][:, i], s["x"][:, i], color=f"C{i}", label=n)
        ax[0].plot(s["y"][0, i], s["x"][0, i], "o", color=f"C{i}")
    for i in range(N):
        ax[1].plot(s["t"], s["alpha_e"][:, i] * DEG, color=f"C{i + 1}", label=names[i + 1])
    ax[1].axhspan(-1, 1, color="0.9")
    ax[1].set_ylim(-10, 10)
    ax[1].set(xlabel="t (s)", ylabel="alpha_e (deg)", title="bearing error alpha_e, band +-1 deg")
    ax[1].legend(fontsize=8), ax[1].grid(alpha=0.3)
    ax[0].grid(alpha=0.3)
    _ned_axes(ax[0], "tracks (NED)")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_figure3(res: dict, path: str | Path) -> Path:
    """The letter's Fig. 3 for several laws on one scenario: (a) the trajectories, (b) the
    target reward, (c) psi_e, (d) the RBF weight norms of DDPG and LOS. ``res`` maps a law to
    (metrics, time series) of ``usv_marl.evaluate.run``."""
    fig, ax = plt.subplots(2, 2, figsize=(12, 8))
    sc = next(iter(res.values()))[0]["config"]["scenario"]
    s0, e0 = sc["path"]["start"], sc["path"]["end"]
    ax[0, 0].plot([s0[1], e0[1]], [s0[0], e0[0]], "k--", lw=1, label="path")
    for g, (_m, s) in res.items():
        ax[0, 0].plot(s["y"], s["x"], label=g)
        ax[0, 1].plot(s["t"], s["reward_target"], label=g)
        ax[1, 0].plot(s["t"], s["psi_e"] * DEG, label=g)
        if g in ("ddpg", "los"):
            ax[1, 1].plot(s["t"], s["W1_norm"], label=f"{g}: |W1|")
            ax[1, 1].plot(s["t"], s["W3_norm"], "--", label=f"{g}: |W3|")
    ax[0, 0].set(title="(a) trajectories (NED)", xlabel="y east (m)", ylabel="x north (m)")
    ax[0, 0].set_xlim(-15, 10)
    ax[0, 1].set(title="(b) target reward r_PF", xlabel="t (s)")
    ax[1, 0].set(title="(c) heading error psi_e (deg)", xlabel="t (s)")
    ax[1, 1].set(title="(d) RBF weight norms", xlabel="t (s)")
    for a in ax.flat:
        a.legend(fontsize=8), a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
