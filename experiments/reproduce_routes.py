"""Beyond straight lines: every guidance law on waypoint routes, and the survey in formation.

    python experiments/reproduce_routes.py [--out experiments/results/routes] [--routes 32] [--seed 2026]

1. Every law (the shipped PFACN as ``ddpg``, LOS, PLOS, ILOS, ALOS, CLOS) on ``scenario=route``
   and on ``--routes`` random routes drawn from the envs' ``random_route`` distribution with a
   fixed seed (2-6 legs of 30-150 m, turns up to 150 deg, ``usv_marl.route.random_routes``),
   each started as ``scenario=route`` starts: 10 m to port of its first leg, heading along it,
   at rest, 1 m/s, disturbance and uncertainty on (random phase of omega(t) per route). All
   laws and routes run as one batch of the closed loop.
2. ``scenario=survey`` with the shipped PFACN and FACN (2 followers, then 4 with no retraining),
   and with ILOS and CLOS as every vehicle's heading law.

Writes ``report.md``, ``results.json`` and figures into ``--out``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch
from hydra import compose, initialize_config_dir

from usv_marl.config import register_configs, validate_route
from usv_marl.evaluate import make_pf_guidance, run
from usv_marl.geometry import PathErrors
from usv_marl.metrics import route_metrics
from usv_marl.provenance import REPO_ROOT as ROOT
from usv_marl.provenance import cpu_model, git_commit
from usv_marl.rollout import Plant, simulate_route
from usv_marl.route import as_waypoints, random_routes, route_duration, turn_angles
from usv_marl.vessel import VesselState

LAWS = ["ddpg", "los", "plos", "ilos", "alos", "clos"]
# 4 followers with no retraining: the two abeam slots of the default, and two more on the same
# offset paths at 135 deg (behind them), so the formation stays 20 m wide on 40 m crossings
FOUR = (
    "[{offset:10,alpha_d_deg:90,start_along:10},{offset:-10,alpha_d_deg:-90,start_along:-10},"
    "{offset:10,alpha_d_deg:135,start_along:-5},{offset:-10,alpha_d_deg:-135,start_along:-15}]"
)


class MixedGuidance:
    """Several guidance laws side by side in one batch: law i steers the vessels of slice i."""

    def __init__(self, laws: list, size: int):
        self.laws, self.size = laws, size

    def _slices(self):
        return [slice(i * self.size, (i + 1) * self.size) for i in range(len(self.laws))]

    def reset(self, batch_shape, device, dtype):
        for g in self.laws:
            g.reset((self.size,), device, dtype)

    def restart(self, mask):
        for g, sl in zip(self.laws, self._slices()):
            g.restart(mask[sl])

    @property
    def integral(self) -> bool:  # the task keeps y_int if any law reads it
        return any(getattr(g, "integral", False) for g in self.laws)

    def __call__(self, e, s, gamma_p, end, dt, y_int=None):
        out = [
            g(
                PathErrors(*(a[sl] for a in e)),
                VesselState(*(a[sl] for a in s)),
                gamma_p[sl],
                end[sl],
                dt,
                None if y_int is None else y_int[sl],
            )
            for g, sl in zip(self.laws, self._slices())
        ]
        return torch.cat(out)


def route_batch(cfg, n: int, seed: int):
    """(waypoints (1 + n, W, 2), last leg (1 + n,), poses (x, y, psi) (1 + n,), phases, durations):
    ``scenario=route`` first, then n random routes, each started 10 m to port of its first leg."""
    default = as_waypoints(cfg.scenario.route.waypoints, dtype=torch.float64)
    gen = torch.Generator().manual_seed(seed)
    rnd, last = random_routes(gen, n)
    W = max(default.shape[0], rnd.shape[1])
    pad = (
        default[-1]
        + (default[-1] - default[-2])
        * torch.arange(1, W - default.shape[0] + 1, dtype=torch.float64)[:, None]
    )
    wp = torch.cat((torch.cat((default, pad))[None], rnd))
    last = torch.cat((torch.tensor([default.shape[0] - 2]), last))
    g = torch.atan2(wp[:, 1, 1] - wp[:, 0, 1], wp[:, 1, 0] - wp[:, 0, 0])
    # 10 m to port: -10 along the starboard normal (-sin g, cos g)
    x = wp[:, 0, 0] + 10.0 * torch.sin(g)
    y = wp[:, 0, 1] - 10.0 * torch.cos(g)
    phase = torch.cat((torch.zeros(1), 600.0 * torch.rand(n, generator=gen, dtype=torch.float64)))
    pts = [wp[i, : int(last[i]) + 2].tolist() for i in range(1 + n)]
    durations = [route_duration(p, float(cfg.scenario.speed)) for p in pts]
    return wp, last, (x, y, g), phase, durations, pts


def compare_laws(n: int, seed: int, checkpoint: str | None, quick: bool = False) -> dict:
    cfg = compose("evaluate", overrides=["scenario=route", "figures=false"])
    validate_route(cfg.scenario.route)
    wp, last, pose, phase, durations, pts = route_batch(cfg, n, seed)
    if quick:
        durations = [60.0] * len(durations)
    B, L = wp.shape[0], len(LAWS)
    laws = []
    for g in LAWS:
        ov = [f"guidance={g}", "scenario=route"] + (
            [f"guidance.checkpoint={checkpoint}"] if g == "ddpg" and checkpoint else []
        )
        laws.append(make_pf_guidance(compose("evaluate", overrides=ov)))
    sc = cfg.scenario
    rep = lambda a: torch.as_tensor(a).repeat(L)
    t0 = time.perf_counter()
    s = simulate_route(
        Plant.of(cfg),
        MixedGuidance(laws, B),
        wp.float().repeat(L, 1, 1),
        rep(last),
        float(sc.route.acceptance_radius),
        sc.route.switching,
        tuple(rep(p.float()) for p in pose),
        float(sc.speed),
        max(durations),
        time_offset=rep(phase.float()),
        stop_when_completed=True,
    )
    wall = time.perf_counter() - t0
    dt = float(cfg.sim.dt)
    per = {}
    for li, g in enumerate(LAWS):
        rows = []
        for b in range(B):
            j = li * B + b
            one = {k: v[:, j] for k, v in s.items() if np.ndim(v) == 2}
            keep = one["t"] < durations[b] - 1e-9  # each route judged over its own duration
            one = {k: v[keep] for k, v in one.items()}
            rows.append(route_metrics(one, turn_angles(torch.tensor(pts[b])).numpy(), dt))
        per[g] = rows
    return {"per": per, "series": s, "B": B, "pts": pts, "wall_s": wall, "steps": len(s["t"])}


def law_table(per: dict, which: slice) -> list[dict]:
    out = []
    for g, rows in per.items():
        rs = rows[which]
        rmse = [
            r["leg_cross_track_rmse_mean"] for r in rs if r["leg_cross_track_rmse_mean"] is not None
        ]
        worst = [
            r["leg_cross_track_rmse_max"] for r in rs if r["leg_cross_track_rmse_max"] is not None
        ]
        over = [r["turn_overshoot_max_m"] for r in rs if r["turn_overshoot_max_m"] is not None]
        over_mean = [
            r["turn_overshoot_mean_m"] for r in rs if r["turn_overshoot_mean_m"] is not None
        ]
        # a law that never completes a leg or a turn has no figure for it (None), not a crash
        mean = lambda v: float(np.mean(v)) if v else None
        top = lambda v: float(np.max(v)) if v else None
        out.append(
            {
                "law": g,
                "completed": sum(r["route_completed"] for r in rs),
                "routes": len(rs),
                "leg_rmse_mean": mean(rmse),
                "leg_rmse_worst": top(worst),
                "overshoot_mean": mean(over_mean),
                "overshoot_max": top(over),
            }
        )
    return out


# the leader's speed near turns, fixed before the runs: half speed from 10 m before a waypoint to 20 m after it
SLOW_TURNS = "scenario.turn_speed.enabled=true"  # conf/scenario/survey.yaml: 0.5 m/s, 10 m before, 20 m after
# the survey's follower options before 2026-12-24 (results log): 15 m chords, no projection, no
# corner wait, no station keeping, the letter's eq. (5)
BEFORE = [
    "scenario.follower_corner_cut=15",
    "scenario.follower_speed_projection=false",
    "scenario.follower_corner_wait=false",
    "scenario.follower_station_keeping.enabled=false",
    "formation.potential_damping=false",
]
LETTER_EQ5 = "formation.potential_damping=false"  # eq. (5) as the letter has it, undamped
LABELS = {  # the report's row labels beside the law and the fleet size
    "slowturns": "leader slows near turns",
    "before": "follower options before 2026-12-24 (15 m chords, none of the others)",
    "letter": "the letter's eq. (5), undamped",
}


def survey_runs(out: Path, extra: list[str]) -> dict:
    res = {}
    cases = {
        "ddpg_2": ["formation.heading=ddpg"],
        "ddpg_4": ["formation.heading=ddpg", f"scenario.followers={FOUR}"],
        "ilos_2": ["formation.heading=ilos"],
        "clos_2": ["formation.heading=clos"],
        "ddpg_2_letter": ["formation.heading=ddpg", LETTER_EQ5],
        "ddpg_4_letter": ["formation.heading=ddpg", f"scenario.followers={FOUR}", LETTER_EQ5],
        "ddpg_2_slowturns": ["formation.heading=ddpg", SLOW_TURNS],
        "ddpg_4_slowturns": ["formation.heading=ddpg", f"scenario.followers={FOUR}", SLOW_TURNS],
        "ddpg_2_before": ["formation.heading=ddpg", *BEFORE],
        "ddpg_4_before": ["formation.heading=ddpg", f"scenario.followers={FOUR}", *BEFORE],
    }
    for name, ov in cases.items():
        t0 = time.perf_counter()
        figures = "true" if name in ("ddpg_2", "ddpg_4", "ddpg_2_slowturns") else "false"
        m = run(
            compose("evaluate", overrides=["scenario=survey", f"figures={figures}", *ov, *extra]),
            out / "survey" / name,
        )
        m["wall_s"] = time.perf_counter() - t0
        res[name] = m
        print(
            f"survey {name}: completed {m['route_completed']}, kept >= {m['formation_kept_fraction_min']:.3f}, "
            f"recovery max {m['turn_recovery_max_s']} s ({m['wall_s']:.0f} s)",
            flush=True,
        )
    return res


def figure_routes(res: dict, out: Path) -> Path:
    s, B, pts = res["series"], res["B"], res["pts"]
    show = list(range(min(6, B)))
    fig, axes = plt.subplots(2, 3, figsize=(15, 9.5))
    for a, b in zip(axes.flat, show):
        p = np.asarray(pts[b])
        a.plot(p[:, 1], p[:, 0], "k--", lw=1, label="route")
        for x, y in p[1:]:
            a.add_patch(plt.Circle((y, x), 5.0, fill=False, ec="0.6", lw=0.5))
        for li, g in enumerate(LAWS):
            j = li * B + b
            done = s["completed"][:, j] > 0.5
            k = np.argmax(done) if done.any() else len(done)
            a.plot(s["y"][:k, j], s["x"][:k, j], lw=1.0, label=g)
        a.set_aspect("equal", "datalim"), a.grid(alpha=0.3)
        a.set_title("scenario=route" if b == 0 else f"random route {b}")
        a.set_xlabel("y east (m)"), a.set_ylabel("x north (m)")
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    path = out / "routes.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def fmt(v, nd=3):
    return "-" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))


def policies(args) -> str:
    """Which PFACN and FACN the report judges."""
    if not (args.checkpoint or args.facn):
        return "The shipped PFACN (`ddpg`) and FACN"
    return f"The PFACN `{args.checkpoint or 'shipped'}` (`ddpg`) and the FACN `{args.facn or 'shipped'}`"


def report(res: dict, survey: dict, out: Path, args, cpu: str) -> None:
    per = res["per"]
    default = law_table(per, slice(0, 1))
    rnd = law_table(per, slice(1, None))
    commit = git_commit(short=True)
    lines = [
        "# Waypoint routes and the survey in formation",
        "",
        f"Generated by `python experiments/reproduce_routes.py` (`make reproduce-routes`) at commit {commit}, "
        f"{datetime.date.today()}, on {cpu} (2 cores). {policies(args)} run with no retraining; "
        'routes are defined in docs/model.md ("Waypoint routes"). Leg RMSE: each leg\'s cross-track RMSE after its '
        "first 15 s (the whole leg if shorter); overshoot: the largest excursion to the outside of a turn.",
        "",
        "## scenario=route (the default transit: turns of 45, 90 and 135 deg)",
        "",
        "| law | completed | mean leg RMSE (m) | worst leg RMSE (m) | mean turn overshoot (m) | max turn overshoot (m) |",
        "|---|---|---|---|---|---|",
    ]
    for r in default:
        lines.append(
            f"| {r['law']} | {r['completed']}/1 | {fmt(r['leg_rmse_mean'])} | {fmt(r['leg_rmse_worst'])} | "
            f"{fmt(r['overshoot_mean'])} | {fmt(r['overshoot_max'])} |"
        )
    lines += [
        "",
        f"## {args.routes} random routes (envs' `random_route` distribution, seed {args.seed})",
        "",
        "Mean leg RMSE is the mean over routes of each route's mean leg RMSE; worst is the largest leg RMSE of any "
        "route; overshoots likewise.",
        "",
        "| law | completed | mean leg RMSE (m) | worst leg RMSE (m) | mean turn overshoot (m) | max turn overshoot (m) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rnd:
        lines.append(
            f"| {r['law']} | {r['completed']}/{r['routes']} | {fmt(r['leg_rmse_mean'])} | {fmt(r['leg_rmse_worst'])} | "
            f"{fmt(r['overshoot_mean'])} | {fmt(r['overshoot_max'])} |"
        )
    ours = {r["law"]: r for r in rnd}["ddpg"]
    best = min(
        (r for r in rnd if r["law"] in ("ilos", "alos", "clos")),
        key=lambda r: r["leg_rmse_mean"] if r["leg_rmse_mean"] is not None else float("inf"),
    )
    verdict = (
        "below"
        if ours["leg_rmse_mean"] is not None and ours["leg_rmse_mean"] < best["leg_rmse_mean"]
        else "above"
    )
    lines += [
        "",
        f"On the random routes the shipped PFACN completes {ours['completed']}/{ours['routes']} with a mean leg RMSE of "
        f"{fmt(ours['leg_rmse_mean'])} m, {verdict} the best of ILOS, ALOS and CLOS ({best['law']}, {best['leg_rmse_mean']:.3f} m).",
        "",
        f"All {len(LAWS)} laws x {res['B']} routes ran as one batch: {res['steps']} steps in {res['wall_s']:.0f} s.",
        "",
        "![routes](routes.png)",
        "",
        "## scenario=survey (lawnmower of 4 x 150 m legs, 40 m apart, 1 m/s, disturbance on)",
        "",
        "Kept: the fraction of time with |alpha_e| < 2 deg after first forming (worst follower). Recovery: per turn, the "
        "time after the leader's switch until |alpha_e| < 2 deg is regained and held 5 s (worst follower and turn). "
        "Max in turns: the largest |alpha_e| from 15 s before to 20 s after a leader switch.",
        "",
        "| heading law, followers | completed | route time (s) | leader mean leg RMSE (m) | kept (min) | recovery max (s) | max alpha_e in turns (deg) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, m in survey.items():
        law, n, *option = name.split("_")
        label = "".join(f", {LABELS[o]}" for o in option)
        lines.append(
            f"| {law}, {n}{label} | {m['route_completed']} | {fmt(m['route_time_s'], 1)} | {fmt(m['leg_cross_track_rmse_mean'])} | "
            f"{fmt(m['formation_kept_fraction_min'])} | {fmt(m['turn_recovery_max_s'], 1)} | "
            f"{fmt(m['max_alpha_error_in_turns_deg'], 1)} |"
        )
    lines += [""]
    for case in ("ddpg_2", "ddpg_4"):
        lines += [
            f"Per follower (shipped policies, {case[-1]} followers): "
            + "; ".join(
                f"follower_{i}: kept {f['formation_kept_fraction']:.3f}, recoveries "
                + ", ".join(fmt(r, 1) for r in f["turn_recovery_s"])
                + " s"
                for i, f in enumerate(survey[case]["followers"])
            ),
            "",
        ]
    lines += [
        "![survey](survey/ddpg_2/fig5_formation.png)",
        "",
        "Fleet GIFs: [2 followers](survey/ddpg_2/fleet.gif), "
        "[4 followers](survey/ddpg_4/fleet.gif).",
        "",
    ]
    (out / "report.md").write_text("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "experiments/results/routes"))
    ap.add_argument("--routes", type=int, default=32)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument(
        "--checkpoint",
        default=None,
        help="a PFACN actor or stage checkpoint instead of the shipped one (routes and survey)",
    )
    ap.add_argument(
        "--facn", default=None, help="a FACN checkpoint instead of the shipped one (survey)"
    )
    ap.add_argument(
        "--quick",
        action="store_true",
        help="a smoke run of the pipeline: 1 random route, a 2-leg survey",
    )
    args = ap.parse_args()
    if args.quick:
        args.routes = 1
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    register_configs()
    cpu = cpu_model()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        res = compare_laws(args.routes, args.seed, args.checkpoint, args.quick)
        print(f"laws on routes: {res['steps']} steps in {res['wall_s']:.0f} s", flush=True)
        figure_routes(res, out)
        extra = (
            ["scenario.route.waypoints=[[0,0],[40,0],[40,40]]", "scenario.duration=60"]
            if args.quick
            else []
        )
        if args.checkpoint:
            extra += ["guidance=ddpg", f"guidance.checkpoint={args.checkpoint}"]
        if args.facn:
            extra.append(f"formation.facn_checkpoint={args.facn}")
        survey = survey_runs(out, extra)
    report(res, survey, out, args, cpu)
    slim = {
        "routes": dict(res["per"].items()),
        "route_points": res["pts"],
        "survey": {
            k: {kk: vv for kk, vv in m.items() if kk != "config"} for k, m in survey.items()
        },
        "cpu": cpu,
    }
    (out / "results.json").write_text(json.dumps(slim, indent=1))
    print(out / "report.md")


if __name__ == "__main__":
    main()
