"""The metrics of a run: what ``metrics.json`` reports for path following and routes, and the
summaries of batches of episodes.

Every function takes the time series of ``usv_marl.rollout.simulate_route`` (or of the
formation task) as NumPy arrays, so the same numbers come from every law and every env.
"""

from __future__ import annotations

import numpy as np

from usv_marl.rewards import DEG


def take(series: dict[str, np.ndarray], idx) -> dict[str, np.ndarray]:
    """One vessel's series (index ``idx`` into the batch axes)."""
    idx = idx if isinstance(idx, tuple) else (idx,)
    return {k: (v[(slice(None), *idx)] if v.ndim > 1 else v) for k, v in series.items()}


def _rms(a: np.ndarray) -> float | None:
    """RMS of a; None (not defined) for an empty window, e.g. "after 25 s" of a 20 s run."""
    return float(np.sqrt(np.mean(a * a))) if a.size else None


# the generalisation tests' criterion: |y_e| < 0.5 m held by 40 s
CONVERGED_BAND_M, CONVERGED_BY_S = 0.5, 40.0


def converged(settling_time_s: float | None, by: float = CONVERGED_BY_S) -> bool:
    """Whether a run settled (``settling_time``) by ``by`` seconds."""
    return settling_time_s is not None and settling_time_s <= by


def settling_time(t: np.ndarray, err: np.ndarray, band: float) -> float | None:
    """First time after which |err| < band holds to the end of the series (None if never)."""
    outside = np.nonzero(np.abs(err) >= band)[0]
    if outside.size == 0:
        return float(t[0])
    k = outside[-1] + 1
    return float(t[k]) if k < len(t) else None


def pf_metrics(s: dict[str, np.ndarray], dt: float) -> dict:
    """Metrics of one path-following run (series of one vessel, 1-D arrays)."""
    t, y_e = s["t"], s["y_e"]
    after25, after5 = t >= 25.0 - 1e-9, t >= 5.0 - 1e-9
    y0 = y_e[0]
    if abs(y0) > 1e-9:
        overshoot = float(max(0.0, np.max(-np.sign(y0) * y_e)))
    else:
        overshoot = float(np.max(np.abs(y_e)))
    sat = (np.abs(s["tau_u_cmd"]) > s["tau_u_max"]) | (np.abs(s["tau_r_cmd"]) > s["tau_r_max"])
    w_max = float(max(s["W1_norm"].max(), s["W3_norm"].max())) if bool(s["has_weights"]) else None
    # Final state: one step past the last record would need the post-step state; the last
    # recorded row (t = T - dt) is used, which is what the time series shows.
    return {
        "cross_track_rmse_after_25s": _rms(y_e[after25]),
        "cross_track_rmse": _rms(y_e),
        "max_overshoot_m": overshoot,
        "settling_time_s": settling_time(t, y_e, CONVERGED_BAND_M),
        "final_cross_track_m": float(y_e[-1]),
        "heading_error_final_deg": float(s["psi_e"][-1] * DEG),
        "surge_error_rmse": _rms((s["u_d"] - s["u"])[after5]),
        "yaw_rate_error_rmse": _rms((s["r_d"] - s["r"])[after5]),
        "tau_u_abs_max": float(np.abs(s["tau_u"]).max()),
        "tau_r_abs_max": float(np.abs(s["tau_r"]).max()),
        "tau_u_cmd_abs_max": float(np.abs(s["tau_u_cmd"]).max()),
        "tau_r_cmd_abs_max": float(np.abs(s["tau_r_cmd"]).max()),
        "saturation_fraction": float(sat.mean()),
        "weight_norm_max": w_max,
        "command_total_variation": float(np.abs(np.diff(s["r_d"])).sum()),
        "mean_reward_target": float(s["reward_target"].mean()),
        "duration_s": float(t[-1] + dt),
    }


def pf_episodes_summary(
    series: dict[str, np.ndarray],
    dt: float,
    by: float = CONVERGED_BY_S,
    band: float = CONVERGED_BAND_M,
    runaway: float = 5.0,
    far: float = 2.0,
) -> dict:
    """Per-episode metrics (``pf_metrics`` of every vessel of a batched ``simulate_pf``) and
    their summary: how many converge (|y_e| < ``band`` held from ``by`` seconds or earlier to
    the end, the generalisation tests' criterion), the median and 90th percentile of the y_e
    RMSE after 25 s, the median of the episodes' ``command_total_variation``, and how many end
    more than ``far`` metres (``far``) and more than ``runaway`` metres (``runaway``) off the
    path."""
    n = series["y_e"].shape[1]
    per = [pf_metrics(take(series, i), dt) for i in range(n)]
    settle = [settling_time(series["t"][:, i], series["y_e"][:, i], band) for i in range(n)]
    for m, t in zip(per, settle):
        m["settling_time_s"] = t
    rmse = np.array(
        [
            m["cross_track_rmse_after_25s"]
            for m in per
            if m["cross_track_rmse_after_25s"] is not None
        ]
    )
    converged_ = [converged(t, by) for t in settle]
    times = [t for t, c in zip(settle, converged_) if c]
    return {
        "episodes": n,
        "converged": int(sum(converged_)),
        "converged_fraction": float(np.mean(converged_)),
        "settling_time_median_s": float(np.median(times)) if times else None,
        "rmse_after_25s_median": float(np.median(rmse))
        if rmse.size
        else None,  # None: runs of 25 s or less
        "rmse_after_25s_p90": float(np.percentile(rmse, 90)) if rmse.size else None,
        "command_total_variation_median": float(
            np.median([m["command_total_variation"] for m in per])
        ),
        "far": int(sum(abs(m["final_cross_track_m"]) > far for m in per)),
        "runaway": int(sum(abs(m["final_cross_track_m"]) > runaway for m in per)),
        "per_episode": [
            {
                k: m[k]
                for k in ("cross_track_rmse_after_25s", "settling_time_s", "final_cross_track_m")
            }
            for m in per
        ],
    }


# a follower is formed while |alpha_e| < 1 deg (the band of eq. (5))
FORMATION_BAND_DEG = 1.0


def formation_episodes_summary(alpha_e: np.ndarray, dt: float, settle_by: float = 25.0) -> dict:
    """Over a batch of formation episodes, ``alpha_e`` (T, E, N) in rad at t = dt, 2 dt, ...:
    how many follower-episodes settle (|alpha_e| < 1 deg held from some t_s <= ``settle_by`` to
    the end), the median and 90th percentile of t_s, and the band exits after each one's first
    entry (a follower that leaves its band again has overshot it or drifted out)."""
    T, E, N = alpha_e.shape
    t = (np.arange(T) + 1) * dt
    inside = np.abs(alpha_e) * DEG < FORMATION_BAND_DEG
    times, exits = [], 0
    for e in range(E):
        for i in range(N):
            x = inside[:, e, i]
            if x.any():
                first = int(np.argmax(x))
                exits += int(np.sum(x[first:-1] & ~x[first + 1 :]))
            ts = settling_time(t, alpha_e[:, e, i] * DEG, FORMATION_BAND_DEG)
            if ts is not None and ts <= settle_by:
                times.append(ts)
    return {
        "follower_episodes": E * N,
        "settled": len(times),
        "settle_time_median_s": float(np.median(times)) if times else None,
        "settle_time_p90_s": float(np.percentile(times, 90)) if times else None,
        "band_exits": exits,
    }


# a leg's cross-track RMSE is taken after its first 15 s (the whole leg if shorter)
ROUTE_LEG_SKIP_S = 15.0


def route_metrics(
    s: dict[str, np.ndarray], turns: np.ndarray, dt: float, skip_s: float = ROUTE_LEG_SKIP_S
) -> dict:
    """Metrics of one vessel's run along a route (series of ``simulate_route`` or of the
    formation task, 1-D arrays ``t``, ``y_e``, ``leg``, ``completed``), with ``turns`` the
    route's signed turn at each inner waypoint (rad, ``route.turn_angles``).

    Per leg: when it began and how long it lasted, ``cross_track_rmse`` (after its first
    ``skip_s`` seconds, or over the whole leg if it is shorter), ``max_cross_track_m`` and
    ``turn_overshoot_m``, the largest excursion to the outside of the turn into it
    (max(0, -sign(turn) y_e); None for the first leg). Rows after completion do not count."""
    t, y_e = s["t"], s["y_e"]
    leg, done = s["leg"].astype(int), s["completed"] > 0.5
    k_done = np.nonzero(done)[0]
    legs = []
    for j in range(len(turns) + 1):
        rows = (leg == j) & ~done
        if not rows.any():
            legs.append(
                {
                    "leg": j,
                    "reached": False,
                    "start_s": None,
                    "duration_s": None,
                    "cross_track_rmse": None,
                    "max_cross_track_m": None,
                    "turn_overshoot_m": None,
                }
            )
            continue
        t_in = float(t[rows][0])
        duration = float(t[rows][-1] - t_in + dt)
        window = rows & (t >= t_in + skip_s - 1e-9) if duration > skip_s else rows
        over = None if j == 0 else float(max(0.0, np.max(-np.sign(turns[j - 1]) * y_e[rows])))
        legs.append(
            {
                "leg": j,
                "reached": True,
                "start_s": t_in,
                "duration_s": duration,
                "cross_track_rmse": _rms(y_e[window]),
                "max_cross_track_m": float(np.max(np.abs(y_e[rows]))),
                "turn_overshoot_m": over,
            }
        )
    rmse = [g["cross_track_rmse"] for g in legs if g["cross_track_rmse"] is not None]
    over = [g["turn_overshoot_m"] for g in legs if g["turn_overshoot_m"] is not None]
    return {
        "route_completed": bool(k_done.size),
        "route_time_s": float(t[k_done[0]]) if k_done.size else None,
        "legs_reached": int(sum(g["reached"] for g in legs)),
        "leg_cross_track_rmse_mean": float(np.mean(rmse)) if rmse else None,
        "leg_cross_track_rmse_max": float(np.max(rmse)) if rmse else None,
        "turn_overshoot_mean_m": float(np.mean(over)) if over else None,
        "turn_overshoot_max_m": float(np.max(over)) if over else None,
        "legs": legs,
    }
