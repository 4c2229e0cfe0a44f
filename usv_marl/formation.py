"""Formation evaluation on ``FleetTask`` (the envs' task logic): the letter's Figs. 4-5.

Every vehicle steers along its own path with a path-following policy (the PFACN by
default); the leader holds the common speed u_c (with an optional burst); each follower
commands u_d = u_DRL from the shared FACN, or, with the potential function, u_c +
zeta_u(alpha_e) once |alpha_e| < 1 deg (eq. (5)), by default less its closing speed on the slot
(the damped eq. (5), docs/model.md). u_c reaches each follower once, at t = 0.
"""

from __future__ import annotations

import numpy as np
import torch
from omegaconf import OmegaConf

from usv_marl.rewards import DEG


def fleet_config(sc, sim, vessel, controller, heading, potential: bool, damping: bool = False):
    """The ``FleetConfig`` of the formation scenario ``sc`` (``paper_formation`` or ``survey``)
    with the given sim, vessel and controller configs; ``potential``: eq. (5) applied,
    ``damping``: the damped eq. (5) (docs/model.md, "A damped eq. (5)")."""
    from usv_marl.envs.fleet import FleetConfig

    b = sc.leader_burst
    route = sc.get("route")
    # the survey: the leader's route, the followers on it moved by their offsets
    if route is not None:

        def window(name):
            ts = sc.get(name)
            if ts is None or not ts.enabled:
                return None
            return {k: float(ts[k]) for k in ("speed", "before", "after")}

        where = {
            "route": [[float(a) for a in p] for p in route.waypoints],
            "acceptance_radius": float(route.acceptance_radius),
            "switching": str(route.switching),
            "follower_corner_cut": float(sc.follower_corner_cut),
            "follower_speed_projection": bool(sc.follower_speed_projection),
            "follower_corner_wait": bool(sc.follower_corner_wait),
            "turn_speed": window("turn_speed"),
            "follower_turn_speed": window("follower_turn_speed"),
        }
    else:
        where = {"path_start": tuple(sc.path.start), "path_end": tuple(sc.path.end)}
    hold = sc.get("heading_hold_speed")
    sk = sc.get("follower_station_keeping")
    if sk is not None and sk.enabled:
        from usv_marl.station_keeping import StationKeeping

        where["follower_station_keeping"] = {k: float(sk[k]) for k in StationKeeping._fields}
    return FleetConfig(
        task="formation",
        heading_hold_speed=None if hold is None else float(hold),
        num_followers=len(sc.followers),
        followers=[
            {
                "offset": float(f.offset),
                "alpha_d_deg": float(f.alpha_d_deg),
                "start_along": float(f.start_along),
            }
            for f in sc.followers
        ],
        max_steps=int(round(sc.duration / sim.dt)),
        **where,
        speed=float(sc.speed),
        speed_burst=None
        if b is None
        else {"start": float(b.start), "end": float(b.end), "speed": float(b.speed)},
        faults=[
            {"agent": f"follower_{int(lv.follower)}", "t": float(lv.t)}
            for lv in (sc.get("leaves") or [])
        ],
        corridor=1e9,
        heading_policy=heading,
        potential_field=potential,
        potential_damping=damping,
        sim=OmegaConf.to_object(sim),
        vessel=OmegaConf.to_object(vessel),
        controller=OmegaConf.to_object(controller),
        disturbance=OmegaConf.to_object(sc.disturbance),
        uncertainty=OmegaConf.to_object(sc.uncertainty),
    )


@torch.no_grad()
def simulate_formation(
    sc,
    plant: tuple,
    facn,
    heading,
    potential: bool,
    frames_every: int = 0,
    frames: list | None = None,
    damping: bool = False,
):
    """Run the formation scenario ``sc`` with ``plant`` = (sim, vessel, controller) configs;
    arrays (T, A) for vehicles, (T, N) for followers.
    With ``frames_every`` > 0, an RGB frame of the fleet is appended to ``frames`` every
    that many steps (for a GIF). ``potential``, ``damping``: as in ``fleet_config``."""
    from usv_marl.envs.fleet import INFO_KEYS, FleetTask

    task = FleetTask(fleet_config(sc, *plant, heading, potential, damping), num_envs=1)
    out = task.reset()
    renderer = None
    if frames_every > 0 and frames is not None:
        from usv_marl.envs.render import FleetRenderer

        renderer = FleetRenderer(task)
    rec = {
        k: []
        for k in (
            "t",
            "x",
            "y",
            "psi",
            "u",
            "v",
            "r",
            "u_d",
            "u_drl",
            "r_d",
            "tau_u",
            "tau_r",
            "alpha_e",
            "alpha_e_dot",
            "y_e",
            "leg",
            "completed",
        )
    }
    n = task.cfg.max_steps
    for _ in range(n):
        s = task.core.state
        _, obs_f = task.group_obs(out)
        u_drl = facn(obs_f)  # (1, N)
        action = torch.cat([torch.zeros_like(u_drl[:, :1]), u_drl], 1).to(task.dtype)
        t = task.core.t[0, 0].clone()
        # in force at t (as simulate_route records them)
        leg, completed = task.carry.leg[0], task.carry.completed[0]
        out = task.step(action)
        u_d = task.last_command
        if renderer is not None and len(rec["t"]) % frames_every == 0:
            frames.append(renderer.draw(0))
        for k, v in (
            ("t", t),
            ("x", s.x[0]),
            ("y", s.y[0]),
            ("psi", s.psi[0]),
            ("u", s.u[0]),
            ("v", s.v[0]),
            ("r", s.r[0]),
            ("u_d", u_d[0][1:]),
            ("u_drl", u_drl[0]),
            # every vehicle's r_d and applied torques over [t, t + dt) (out.info, INFO_KEYS)
            ("r_d", out.info[0, :, INFO_KEYS.index("r_d")]),
            ("tau_u", out.info[0, :, INFO_KEYS.index("tau_u")]),
            ("tau_r", out.info[0, :, INFO_KEYS.index("tau_r")]),
            ("alpha_e", obs_f[0, :, 0]),
            ("alpha_e_dot", obs_f[0, :, 1]),
            ("y_e", out.info[0, :, INFO_KEYS.index("y_e")]),
            ("leg", leg),
            ("completed", completed),
        ):
            rec[k].append(v.detach().double().cpu())
    if renderer is not None:
        renderer.close()
    series = {k: torch.stack(v).numpy() for k, v in rec.items()}
    series["communication_events"] = task.communication_events[0, 1:].cpu().numpy()
    # every vehicle's route (A, W, 2; a segment's start and end point, W = 2) and desired bearing alpha_d (A,)
    series["paths"] = route_points(task, 0)
    series["alpha_d"] = task.scen.alpha_d[0].double().cpu().numpy()
    return series


def route_points(task, env_index: int) -> np.ndarray:
    """(A, W, 2) every vehicle's route in env ``env_index`` of a ``FleetTask``, NaN past its last
    waypoint (the padding of routes with fewer legs)."""
    wp = task.scen.waypoints[env_index].double().cpu().numpy().copy()
    last = task.scen.last_leg[env_index].cpu().numpy()
    for i in range(wp.shape[0]):
        wp[i, last[i] + 2 :] = np.nan
    return wp


def _hold_from(t: np.ndarray, ok: np.ndarray, t0: float, t1: float) -> float | None:
    """First time in [t0, t1) after which ``ok`` holds until t1 (None if never)."""
    win = (t >= t0 - 1e-9) & (t < t1 - 1e-9)
    tt, oo = t[win], ok[win]
    if tt.size == 0:
        return None
    bad = np.nonzero(~oo)[0]
    if bad.size == 0:
        return float(tt[0])
    k = bad[-1] + 1
    return float(tt[k]) if k < tt.size else None


def formation_metrics(s: dict, sc) -> dict:
    """Per follower and the fleet's worst, on the formation scenario ``sc``: formation and
    recovery times, the largest |alpha_e| once formed, the total variation of u_d and the
    communication events."""
    t, T = s["t"], float(sc.duration)
    b = sc.leader_burst
    burst_start = float(b.start) if b is not None else T
    burst_end = float(b.end) if b is not None else None
    left = {int(lv.follower): float(lv.t) for lv in (sc.get("leaves") or [])}
    per = []
    for i in range(s["alpha_e"].shape[1]):
        end = left.get(i, T + 1e-6)  # a follower that left is judged only while it was there
        a = np.abs(s["alpha_e"][:, i]) * DEG
        ok = a < 1.0
        ft = _hold_from(t, ok, 0.0, min(burst_start, end))
        rt = (
            _hold_from(t, ok, burst_end, end) if burst_end is not None and burst_end < end else None
        )
        after = (t >= (ft if ft is not None else T)) & (t < end)
        per.append(
            {
                "formation_time_s": ft,
                "recovery_time_s": rt,
                "max_alpha_error_after_formed_deg": float(a[after].max()) if after.any() else None,
                "speed_command_total_variation": float(np.abs(np.diff(s["u_d"][t < end, i])).sum()),
                "communication_events": int(s["communication_events"][i]),
                **({"left_at_s": left[i]} if i in left else {}),
            }
        )

    def worst(k, fn=max):  # over the followers still in the fleet at the end
        v = [p[k] for p in per if "left_at_s" not in p]
        return None if not v or any(x is None for x in v) else fn(v)

    return {
        "followers": per,
        "formation_time_s": worst("formation_time_s"),
        "recovery_time_s": worst("recovery_time_s"),
        "max_alpha_error_after_formed_deg": worst("max_alpha_error_after_formed_deg"),
        "speed_command_total_variation": worst("speed_command_total_variation"),
        "communication_events": sum(p["communication_events"] for p in per),
    }


def plot_formation(s: dict, path, title: str = "", burst=None):
    """Fig. 4/5 style: trajectories, alpha_e, u_d and speeds of every vehicle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = s["t"]
    N = s["alpha_e"].shape[1]
    fig, ax = plt.subplots(2, 2, figsize=(12, 8))
    names = ["leader"] + [f"follower_{i}" for i in range(N)]
    for i, n in enumerate(names):
        ax[0, 0].plot(s["y"][:, i], s["x"][:, i], label=n)
        ax[1, 1].plot(t, s["u"][:, i], label=n)
    for i in range(N):  # same colour per vehicle in every panel
        ax[0, 1].plot(t, s["alpha_e"][:, i] * DEG, color=f"C{i + 1}", label=names[i + 1])
        ax[1, 0].plot(t, s["u_d"][:, i], color=f"C{i + 1}", label=names[i + 1])
    ax[0, 1].axhspan(-1, 1, color="0.9")
    ax[0, 1].set_ylim(-10, 10)
    ax[0, 0].set(title="(a) trajectories (NED)", xlabel="y east (m)", ylabel="x north (m)")
    ax[0, 1].set(title="(b) alpha_e (deg), band +-1 deg", xlabel="t (s)")
    ax[1, 0].set(title="(c) speed command u_d (m/s)", xlabel="t (s)")
    ax[1, 1].set(title="(d) surge speed u (m/s)", xlabel="t (s)")
    for a in ax.flat:
        if burst is not None and a is not ax[0, 0]:
            a.axvspan(burst[0], burst[1], color="orange", alpha=0.1)
        a.legend(fontsize=8), a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


FORMED_DEG = 2.0  # a follower is in formation on a route while |alpha_e| < 2 deg
TURN_WINDOW_S = (15.0, 20.0)  # a turn: from 15 s before the leader's leg switch to 20 s after it
REFORM_HOLD_S = 5.0  # back in formation after a turn: |alpha_e| < 2 deg regained and held 5 s


def survey_metrics(s: dict, dt: float, turns: np.ndarray) -> dict:
    """A formation along a route (``scenario=survey``): the leader's route metrics
    (``route_metrics``) and per follower, over the run up to the leader's completion:
    ``formation_kept_fraction`` (the fraction of time with |alpha_e| < 2 deg after first
    forming), ``max_alpha_error_in_turns_deg`` (in the windows of ``TURN_WINDOW_S`` around
    each leader switch) and ``turn_recovery_s`` (per turn, the time after the leader's switch
    until |alpha_e| < 2 deg is regained and held ``REFORM_HOLD_S``; None if never)."""
    from usv_marl.metrics import route_metrics

    dt, t = float(dt), s["t"]
    lead = route_metrics(
        {"t": t, "y_e": s["y_e"][:, 0], "leg": s["leg"][:, 0], "completed": s["completed"][:, 0]},
        turns,
        dt,
    )
    t_end = lead["route_time_s"] if lead["route_time_s"] is not None else float(t[-1] + dt)
    run = t < t_end - 1e-9
    leg0 = s["leg"][:, 0].astype(int)
    switches = t[np.nonzero(np.diff(leg0))[0] + 1]
    in_turn = np.zeros_like(run)
    for tau in switches:
        in_turn |= (t >= tau - TURN_WINDOW_S[0] - 1e-9) & (t < tau + TURN_WINDOW_S[1] - 1e-9)
    hold = int(round(REFORM_HOLD_S / dt))
    per = []
    for i in range(s["alpha_e"].shape[1]):
        a = np.abs(s["alpha_e"][:, i]) * DEG
        ok = (a < FORMED_DEG) & run
        first = np.nonzero(ok)[0]
        formed = float(t[first[0]]) if first.size else None
        kept = float(ok[(t >= formed) & run].mean()) if formed is not None else 0.0
        # held for REFORM_HOLD_S from row k: a run of `hold` ok rows starting at k
        held = np.convolve(ok.astype(int), np.ones(hold, int), "full")[hold - 1 :] == hold
        recovery = []
        for tau in switches:
            k = np.nonzero(held & (t >= tau - 1e-9))[0]
            recovery.append(float(t[k[0]] - tau) if k.size else None)
        per.append(
            {
                "formed_at_s": formed,
                "formation_kept_fraction": kept,
                "max_alpha_error_in_turns_deg": float(a[in_turn & run].max())
                if (in_turn & run).any()
                else None,
                "turn_recovery_s": recovery,
                "cross_track_rmse": float(np.sqrt(np.mean(s["y_e"][run, i + 1] ** 2))),
            }
        )
    rec = [r for p in per for r in p["turn_recovery_s"]]
    return {
        **lead,
        "followers": per,
        "formation_kept_fraction_min": min(p["formation_kept_fraction"] for p in per),
        "max_alpha_error_in_turns_deg": max(
            (p["max_alpha_error_in_turns_deg"] or 0.0) for p in per
        ),
        "turn_recovery_max_s": None if any(r is None for r in rec) or not rec else max(rec),
        "leader_switch_times_s": [float(x) for x in switches],
    }
