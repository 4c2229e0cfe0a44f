"""``make reproduce``: the letter's results end to end, over seeds, with every baseline and
robustness studies beyond the letter, as one markdown report with confidence intervals.

    python experiments/reproduce.py [--seeds 0 1 2] [--jobs 2] [--out experiments/results/reproduce]

1. **Train** the whole curriculum (pf_source -> pf_target -> formation, default budget)
   for every seed: one Hydra multirun of ``usv_marl.train`` on the joblib launcher
   (``--jobs`` parallel jobs of one thread each). Stages already trained for the same
   config under ``--runs`` are reused (the curriculum cache), so a second call only
   evaluates.
2. **Evaluate** each seed's policies, their seed ensemble (the mean r_d of the seeds' target
   policies, as ``experiments/pretrained.py --select ensemble`` writes it) and every baseline law on the same scenarios, in this
   process: one ``metrics.json`` and ``params.json`` per run under ``OUT/evals/<study>/``.
3. **Aggregate** with ``usv_marl.report`` (mean, std and 95 % bootstrap CI over seeds;
   baselines are deterministic, n = 1) and write ``OUT/report.md`` with Table 1 and
   Figs. 3-5 (seed 0), stating the command, the commit and the date.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np
from hydra import compose, initialize_config_dir

from usv_marl.evaluate import run
from usv_marl.metrics import converged
from usv_marl.plotting import plot_figure3
from usv_marl.provenance import REPO_ROOT as ROOT
from usv_marl.provenance import git_commit, git_dirty
from usv_marl.report import aggregate, write_report
from usv_marl.studies import FLEETS, distribution_run, train_seeds, training_episodes

BASELINES = ["los", "plos", "ilos", "alos", "clos"]
# The algorithms compared on the same seeds and budget: each one's PF curriculum, as
# name -> (experiment, training overrides). ddpg's stages are the main curriculum's (same keys:
# the curriculum cache hands them over untrained).
ALGORITHMS = {
    "ddpg": ("pf_target", []),
    "td3": ("pf_target", ["algorithm=td3"]),
    "td3_guided": ("guided_pf", []),
}
CONVERGED_GOAL = 60  # of the DISTRIBUTION_EPISODES
GOALS_TEXT = (
    f"converges in at least {CONVERGED_GOAL} of the {{n}} episodes and in at least as many as "
    "CLOS; none ends more than 2 m off; the median RMSE after 25 s is at most 0.2 m and below "
    "CLOS's; on `paper_pf` an RMSE after 25 s of at most 0.2 m and a sum abs(delta r_d) of at "
    "most 2; the target stage at least 5x smoother than the source stage on `paper_pf`; and "
    "every generalisation case converges"
)
ALGORITHM_LABELS = {
    "ddpg": "`algorithm=ddpg` (the letter's; the default)",
    "td3": "`algorithm=td3`",
    "td3_guided": "`+experiment=guided_pf` (`algorithm=td3_guided`)",
}
DISTRIBUTION_EPISODES = (
    64,
    2026,
)  # episodes of the training distribution, their seed (as make reproduce-pf)
DIST_METRICS = [
    "converged_fraction",
    "rmse_after_25s_median",
    "rmse_after_25s_p90",
    "far",
    "runaway",
]
ENSEMBLE = "DDPG (seed ensemble)"
S = math.sqrt(0.5)
GENERALISATION = {  # inside the documented training distribution (tests/test_pfacn.py)
    "path 45 deg": [
        "scenario.path.end=[70.71,70.71]",
        f"scenario.initial_pose=[{10 * S},{-10 * S},45]",
    ],
    "path 135 deg": [
        "scenario.path.end=[-70.71,70.71]",
        f"scenario.initial_pose=[{10 * S},{10 * S},135]",
    ],
    "offset +15 m": ["scenario.initial_pose=[0,15,0]"],
    "speed 0.7 m/s": ["scenario.speed=0.7"],
    "speed 1.3 m/s": ["scenario.speed=1.3"],
}
ROBUSTNESS = {  # beyond the letter, on paper_pf
    "letter (disturbance 1x, uncertainty on)": [],
    "disturbance 0.5x": ["scenario.disturbance.scale=0.5"],
    "disturbance 1.5x": ["scenario.disturbance.scale=1.5"],
    "disturbance 2x": ["scenario.disturbance.scale=2.0"],
    "uncertainty off": ["scenario.uncertainty.enabled=false"],
    "noise y_e 0.2 m, psi 2 deg": [
        "scenario.measurement_noise.y_e_std=0.2",
        "scenario.measurement_noise.psi_std_deg=2",
    ],
}
PF_METRICS = [
    "cross_track_rmse_after_25s",
    "mean_reward_target",
    "command_total_variation",
    "settling_time_s",
]
F_METRICS = [
    "formation_time_s",
    "followers.0.formation_time_s",
    "followers.1.formation_time_s",
    "recovery_time_s",
    "speed_command_total_variation",
    "communication_events",
]


def actors(summary: dict) -> dict[str, str]:
    return {st["name"]: st["actor"] for st in summary["stages"]}


class Evaluator:
    """Runs ``usv_marl.evaluate.run`` and files each result under OUT/evals/<study>/."""

    def __init__(self, out: Path):
        self.out = out / "evals"
        self.n = 0

    def __call__(
        self, study: str, params: dict, overrides: list[str], figures: bool = False
    ) -> dict:
        d = self.out / study / f"{self.n:03d}"
        self.n += 1
        cfg = compose("evaluate", overrides=[*overrides, f"figures={str(figures).lower()}"])
        m = run(cfg, d)
        (d / "params.json").write_text(json.dumps({"study": study, **params}))
        return m

    def distribution(
        self, params: dict, overrides: list[str], ep: dict, study: str = "distribution"
    ) -> dict:
        """One policy on the episodes ``ep`` of the training distribution: its summary as the
        run's metrics.json, each episode's metrics beside it."""
        d = self.out / study / f"{self.n:03d}"
        self.n += 1
        m = distribution_run(overrides, ep)
        d.mkdir(parents=True, exist_ok=True)
        (d / "episodes.json").write_text(json.dumps(m.pop("per_episode")))
        (d / "metrics.json").write_text(json.dumps(m, indent=2))
        (d / "params.json").write_text(json.dumps({"study": study, **params}))
        return m


def evaluate_all(
    ev: Evaluator, policies: dict[int, dict[str, str]], train_overrides: list[str] = ()
) -> dict:
    seed0 = min(policies)
    fig3_runs = {}
    # the seeds' target policies as one seed ensemble (pretrained.py --select ensemble), n = 1
    ens = (
        [f"guidance.ensemble=[{','.join(a['pf_target'] for a in policies.values())}]"]
        if len(policies) > 1
        else None
    )
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        # Table 1 and the transfer: paper_pf
        for seed, a in policies.items():
            for stage, method in (
                ("pf_target", "DDPG (target)"),
                ("pf_source", "DDPG (source only)"),
            ):
                m = ev(
                    "table1",
                    {"method": method, "seed": seed},
                    ["scenario=paper_pf", "guidance=ddpg", f"guidance.checkpoint={a[stage]}"],
                )
                if seed == seed0 and stage == "pf_target":
                    fig3_runs["ddpg"] = m
        if ens:
            ev(
                "table1",
                {"method": ENSEMBLE, "seed": 0},
                ["scenario=paper_pf", "guidance=ddpg", *ens],
            )
        for law in BASELINES:
            fig3_runs[law] = ev(
                "table1",
                {"method": law.upper(), "seed": 0},
                ["scenario=paper_pf", f"guidance={law}"],
            )
        # generalisation inside the training distribution
        for case, ov in GENERALISATION.items():
            for seed, a in policies.items():
                ev(
                    "generalisation",
                    {"method": "DDPG", "case": case, "seed": seed},
                    [
                        "scenario=paper_pf",
                        "guidance=ddpg",
                        f"guidance.checkpoint={a['pf_target']}",
                        *ov,
                    ],
                )
            if ens:
                ev(
                    "generalisation",
                    {"method": ENSEMBLE, "case": case, "seed": 0},
                    ["scenario=paper_pf", "guidance=ddpg", *ens, *ov],
                )
            ev(
                "generalisation",
                {"method": "ILOS", "case": case, "seed": 0},
                ["scenario=paper_pf", "guidance=ilos", *ov],
            )
        # beyond the letter: the same DISTRIBUTION_EPISODES episodes of the training distribution
        ep = training_episodes(*DISTRIBUTION_EPISODES, train_overrides=train_overrides)
        for seed, a in policies.items():
            ev.distribution(
                {"method": "DDPG", "seed": seed},
                ["guidance=ddpg", f"guidance.checkpoint={a['pf_target']}"],
                ep,
            )
        if ens:
            ev.distribution({"method": ENSEMBLE, "seed": 0}, ["guidance=ddpg", *ens], ep)
        for law in BASELINES:
            ev.distribution({"method": law.upper(), "seed": 0}, [f"guidance={law}"], ep)
        # robustness beyond the letter
        for cond, ov in ROBUSTNESS.items():
            for seed, a in policies.items():
                ev(
                    "robustness",
                    {"method": "DDPG", "condition": cond, "seed": seed},
                    [
                        "scenario=paper_pf",
                        "guidance=ddpg",
                        f"guidance.checkpoint={a['pf_target']}",
                        *ov,
                    ],
                )
            if ens:
                ev(
                    "robustness",
                    {"method": ENSEMBLE, "condition": cond, "seed": 0},
                    ["scenario=paper_pf", "guidance=ddpg", *ens, *ov],
                )
            for law in BASELINES:
                ev(
                    "robustness",
                    {"method": law.upper(), "condition": cond, "seed": 0},
                    ["scenario=paper_pf", f"guidance={law}", *ov],
                )
        # formation (Figs. 4-5) and plug-and-play with 4 followers, as the letter's system: its
        # curriculum trains without the low-speed LOS blend, and is judged without it (a run
        # whose --train overrides turn env.heading_hold_speed on is still judged without it),
        # and with the letter's eq. (5), not the damped one
        fleets = dict(list(FLEETS.items())[:2])
        for seed, a in policies.items():
            pol = [
                "guidance=ddpg",
                f"guidance.checkpoint={a['pf_target']}",
                f"formation.facn_checkpoint={a['formation']}",
            ]
            for fleet, ov in fleets.items():
                for potential in (False, True) if fleet.startswith("paper") else (True,):
                    variant = "FACN + eq. (5)" if potential else "FACN alone"
                    ev(
                        "formation",
                        {"fleet": fleet, "variant": variant, "seed": seed},
                        [
                            "scenario=paper_formation",
                            "scenario.heading_hold_speed=null",
                            f"formation.potential={str(potential).lower()}",
                            "formation.potential_damping=false",
                            *pol,
                            *ov,
                        ],
                        figures=seed == seed0 and fleet.startswith("paper"),
                    )
    return fig3_runs


def evaluate_algorithms(
    ev: Evaluator, algos: dict[str, dict[int, dict[str, str]]], train_overrides: list[str] = ()
) -> None:
    """Every algorithm's source and target PFACN per seed on ``paper_pf``, its target on the
    training-distribution episodes (the same for every policy) and on the generalisation cases."""
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        ep = training_episodes(*DISTRIBUTION_EPISODES, train_overrides=train_overrides)
        for name, policies in algos.items():
            for seed, a in policies.items():
                pol = ["guidance=ddpg", f"guidance.checkpoint={a['pf_target']}"]
                for stage in ("pf_source", "pf_target"):
                    ev(
                        "algorithms",
                        {"algorithm": name, "stage": stage, "seed": seed},
                        ["scenario=paper_pf", "guidance=ddpg", f"guidance.checkpoint={a[stage]}"],
                    )
                ev.distribution(
                    {"algorithm": name, "seed": seed}, pol, ep, study="algorithms_distribution"
                )
                for case, ov in GENERALISATION.items():
                    ev(
                        "algorithms_generalisation",
                        {"algorithm": name, "case": case, "seed": seed},
                        ["scenario=paper_pf", *pol, *ov],
                    )


def algorithm_rows(ev: Evaluator, algos: dict[str, dict[int, dict]], clos: dict) -> list[str]:
    """The algorithms table: one row per algorithm and seed, then each algorithm's mean; the last
    column names the per-seed goals (``GOALS_TEXT``) the seed misses."""
    pf = {(p["algorithm"], p["stage"], p["seed"]): m for p, m in runs_of(ev, "algorithms")}
    dist = {(p["algorithm"], p["seed"]): m for p, m in runs_of(ev, "algorithms_distribution")}
    gen: dict[tuple, int] = {}
    for p, m in runs_of(ev, "algorithms_generalisation"):
        k = (p["algorithm"], p["seed"])
        gen[k] = gen.get(k, 0) + converged(m["settling_time_s"])
    rows = [
        "| algorithm | seed | converged of "
        f"{DISTRIBUTION_EPISODES[0]} | far (> 2 m at 60 s) | median RMSE after 25 s (m) | "
        "`paper_pf` RMSE after 25 s (m) | `paper_pf` sum abs(delta r_d) | source stage's "
        "`paper_pf` RMSE (m) | source / target "
        f"sum abs(delta r_d) | generalisation cases converged (of {len(GENERALISATION)}) | "
        "PF curriculum (s) | per-seed goals missed |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, summaries in algos.items():
        cols = []
        for seed, v in sorted(summaries.items()):
            d, t, src = dist[name, seed], pf[name, "pf_target", seed], pf[name, "pf_source", seed]
            wall = sum(st["metrics"].get("wall_s", float("nan")) for st in v["stages"])
            c = [
                d["converged"],
                d["far"],
                d["rmse_after_25s_median"],
                t["cross_track_rmse_after_25s"],
                t["command_total_variation"],
                src["cross_track_rmse_after_25s"],
                src["command_total_variation"] / t["command_total_variation"],
                gen.get((name, seed), 0),
                wall,
            ]
            cols.append(c)
            missed = [
                miss
                for miss, bad in (
                    (f"converged < {CONVERGED_GOAL}", c[0] < CONVERGED_GOAL),
                    ("converged < CLOS's", c[0] < clos["converged"]),
                    ("far > 0", c[1] > 0),
                    ("median > 0.2 m", c[2] > 0.2),
                    ("median >= CLOS's", c[2] >= clos["rmse_after_25s_median"]),
                    ("`paper_pf` > 0.2 m", c[3] > 0.2),
                    ("sum abs(delta r_d) > 2", c[4] > 2.0),
                    ("transfer < 5x smoother", c[6] < 5.0),
                    ("a case not converged", c[7] < len(GENERALISATION)),
                )
                if bad
            ]
            rows.append(
                f"| {ALGORITHM_LABELS[name]} | {seed} | {c[0]} | {c[1]} | {c[2]:.3f} | {c[3]:.3f} | "
                f"{c[4]:.2f} | {c[5]:.3f} | {c[6]:.1f}x | {c[7]} | {c[8]:.0f} | "
                f"{'; '.join(missed) or 'none'} |"
            )
        mu = np.mean(np.array(cols, dtype=float), axis=0)
        rows.append(
            f"| {ALGORITHM_LABELS[name]} | **mean** | {mu[0]:.1f} | {mu[1]:.1f} | {mu[2]:.3f} | "
            f"{mu[3]:.3f} | {mu[4]:.2f} | {mu[5]:.3f} | {mu[6]:.1f}x | {mu[7]:.1f} | {mu[8]:.0f} | |"
        )
    return rows


def fig3(ev: Evaluator, out: Path) -> Path:
    res = {}
    for f in sorted((ev.out / "table1").glob("*/params.json")):
        p = json.loads(f.read_text())
        name = {"DDPG (target)": "ddpg"}.get(p["method"], p["method"].lower())
        if name in res or name.startswith("ddpg ("):
            continue
        res[name] = (
            json.loads((f.parent / "metrics.json").read_text()),
            dict(np.load(f.parent / "timeseries.npz")),
        )
    return plot_figure3(res, out / "fig3.png")


def cell(row: dict | None, f: str = "{:.3f}") -> str:
    if row is None or row["n_valid"] == 0:
        return "never" if row is not None else ""
    s = f.format(row["mean"])
    if row["n_valid"] > 1:
        s += f" ± {f.format(row['std'])} [{f.format(row['ci_low'])}, {f.format(row['ci_high'])}]"
    if row["n_missing"]:
        s += f" ({row['n_missing']} of {row['n_runs']} never)"
    return s


def table(rows: list[dict], keys: list[str], metrics: list[str], fmt: dict | None = None) -> str:
    """A markdown table: one line per setting, one column per metric."""
    fmt = fmt or {}
    settings, by = [], {}
    for r in rows:
        k = tuple(r["setting"].get(x) for x in keys)
        if k not in by:
            settings.append(k)
        by.setdefault(k, {})[r["metric"]] = r
    head = (
        "| "
        + " | ".join([*keys, *metrics, "n"])
        + " |\n|"
        + "---|" * (len(keys) + len(metrics) + 1)
        + "\n"
    )
    lines = []
    for k in settings:
        rr = by[k]
        n = max(r["n_runs"] for r in rr.values())
        lines.append(
            "| "
            + " | ".join(
                [*map(str, k), *(cell(rr.get(m), fmt.get(m, "{:.3f}")) for m in metrics), str(n)]
            )
            + " |"
        )
    return head + "\n".join(lines) + "\n"


def pivot(rows: list[dict], row_key: str, col_key: str, metric: str, cols: list[str]) -> str:
    """A markdown table of one metric: settings' ``row_key`` as rows, ``col_key`` as columns."""
    by, order = {}, []
    for r in rows:
        if r["metric"] != metric:
            continue
        k = r["setting"][row_key]
        if k not in by:
            order.append(k)
        by.setdefault(k, {})[r["setting"][col_key]] = r
    head = f"| {row_key} | " + " | ".join(cols) + " |\n|" + "---|" * (len(cols) + 1) + "\n"
    return (
        head
        + "\n".join(
            f"| {k} | " + " | ".join(cell(by[k].get(c)) for c in cols) + " |" for k in order
        )
        + "\n"
    )


def runs_of(ev: Evaluator, study: str):
    """(params, metrics) of every run of a study, in the order they were made."""
    for f in sorted((ev.out / study).glob("*/params.json")):
        yield json.loads(f.read_text()), json.loads((f.parent / "metrics.json").read_text())


def per_seed(ev: Evaluator, study: str, match: dict, metric: str) -> dict[int, float]:
    return {
        p["seed"]: m[metric]
        for p, m in runs_of(ev, study)
        if all(p.get(k) == v for k, v in match.items())
    }


def study_rows(ev: Evaluator, study: str, by: list[str], metrics: list[str]) -> list[dict]:
    rows = aggregate(ev.out / study, by=by, metrics=metrics)
    write_report(
        rows,
        ev.out.parent / "tables" / study,
        plot_metric=metrics[0],
        tensorboard=False,
        title=study,
    )
    return rows


def converged_rows(ev: Evaluator) -> dict:
    """Per generalisation case: how many seeds converge (|y_e| < 0.5 m held by 40 s)."""
    out = {}
    for p, m in runs_of(ev, "generalisation"):
        ok = converged(m["settling_time_s"])
        c = out.setdefault((p["method"], p["case"]), [0, 0, []])
        c[0] += ok
        c[1] += 1
        c[2].append(m["settling_time_s"])
    return out


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="parallel training jobs (joblib, one thread each); 1: one after the other",
    )
    ap.add_argument("--out", type=Path, default=ROOT / "experiments/results/reproduce")
    ap.add_argument(
        "--runs",
        type=Path,
        default=ROOT / "runs",
        help="runs_dir of the training jobs (stage cache)",
    )
    ap.add_argument(
        "--report-only",
        action="store_true",
        help="reuse OUT/evals, only rewrite the tables and report",
    )
    ap.add_argument(
        "--algorithms",
        nargs="*",
        choices=list(ALGORITHMS),
        default=list(ALGORITHMS),
        help="the algorithms table: each one's PF curriculum on the same seeds and budget "
        "(none: no table)",
    )
    ap.add_argument("overrides", nargs="*", help="extra overrides for every training job")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    summaries = train_seeds(a.seeds, a.jobs, a.runs, a.out / "train", a.overrides)
    algos = {
        name: train_seeds(
            a.seeds,
            a.jobs,
            a.runs,
            a.out / f"train_{name}",
            [*ALGORITHMS[name][1], *a.overrides],
            experiment=ALGORITHMS[name][0],
        )
        for name in a.algorithms
    }
    started = datetime.datetime.now(datetime.timezone.utc)
    policies = {s: actors(v) for s, v in sorted(summaries.items())}
    ev = Evaluator(a.out)
    if not (a.report_only and ev.out.exists()):
        if ev.out.exists():
            import shutil

            shutil.rmtree(ev.out)
        evaluate_all(ev, policies, a.overrides)
        evaluate_algorithms(
            ev,
            {n: {sd: actors(v) for sd, v in sorted(x.items())} for n, x in algos.items()},
            a.overrides,
        )
    f3 = fig3(ev, a.out)

    t1 = study_rows(ev, "table1", ["method"], PF_METRICS)
    rob = study_rows(ev, "robustness", ["condition", "method"], ["cross_track_rmse_after_25s"])
    fo = study_rows(ev, "formation", ["fleet", "variant"], F_METRICS)
    gen = converged_rows(ev)
    # (evals made before the study existed, reused with --report-only, have none)
    dist = (
        study_rows(ev, "distribution", ["method"], DIST_METRICS)
        if (ev.out / "distribution").is_dir()
        else None
    )

    commit, dirty = git_commit(short=True), git_dirty()
    how = (
        f"{a.jobs} jobs at a time on the joblib launcher, one thread each"
        if a.jobs > 1
        else "one job after the other (Hydra's basic launcher), every thread of the machine"
    )
    algo_section = ""
    if algos and (ev.out / "algorithms").is_dir():
        clos = next(m for p, m in runs_of(ev, "distribution") if p["method"] == "CLOS")
        arows = algorithm_rows(ev, algos, clos)
        conv = {
            n: np.mean(
                [
                    m["converged"]
                    for p, m in runs_of(ev, "algorithms_distribution")
                    if p["algorithm"] == n
                ]
            )
            for n in algos
        }
        best = max(conv, key=conv.get)
        algo_section = (
            "## Algorithms on the same seeds and budget\n\n"
            f"Each algorithm's PF curriculum (the source reward, then the target reward) for seeds {a.seeds}, "
            f"trained as the main curriculum ({how}); the `ddpg` rows are the main curriculum's own stages. "
            f"Its target policy on the {DISTRIBUTION_EPISODES[0]} training-distribution episodes above, on "
            "`paper_pf` and on the generalisation cases; the source stage's RMSE on `paper_pf`, and 'source / "
            "target', how many times smoother the "
            "target stage's command is than the source stage's on `paper_pf`; the wall-clock is pf_source + "
            "pf_target, of the run that trained them. The per-seed goals: "
            + GOALS_TEXT.format(n=DISTRIBUTION_EPISODES[0])
            + f". CLOS on the same episodes: {clos['converged']} converged, median "
            f"{clos['rmse_after_25s_median']:.3f} m.\n\n" + "\n".join(arows) + "\n\n"
            f"Most episodes converged, on the mean over seeds: {ALGORITHM_LABELS[best]} ({conv[best]:.1f} of "
            f"{DISTRIBUTION_EPISODES[0]}). **The default is `algorithm=ddpg`**, the letter's method, so that "
            "`make train`, Table 1 and Figs. 3-5 reproduce the letter. `algorithm=td3` and the guided "
            "recipe (not in the letter) are options: docs/training.md.\n\n"
        )

    train_rows = [
        "| seed | pf_source (s) | pf_target (s) | formation (s) | curriculum (s) | stages reused from the cache |",
        "|---|---|---|---|---|---|",
    ]
    for sd, v in sorted(summaries.items()):
        w = {st["name"]: st["metrics"].get("wall_s", float("nan")) for st in v["stages"]}
        skipped = [st["name"] for st in v["stages"] if st["skipped"]]
        train_rows.append(
            f"| {sd} | {w['pf_source']:.0f} | {w['pf_target']:.0f} | {w['formation']:.0f} | "
            f"{sum(w.values()):.0f} | {', '.join(skipped) or 'none'} |"
        )
    # the must-show checks, per seed
    rmse = per_seed(ev, "table1", {"method": "DDPG (target)"}, "cross_track_rmse_after_25s")
    los = per_seed(ev, "table1", {"method": "LOS"}, "cross_track_rmse_after_25s")[0]
    plos = per_seed(ev, "table1", {"method": "PLOS"}, "cross_track_rmse_after_25s")[0]
    tv_t = per_seed(ev, "table1", {"method": "DDPG (target)"}, "command_total_variation")
    tv_s = per_seed(ev, "table1", {"method": "DDPG (source only)"}, "command_total_variation")
    rm_s = per_seed(ev, "table1", {"method": "DDPG (source only)"}, "cross_track_rmse_after_25s")
    checks = [
        "| seed | DDPG y_e RMSE after 25 s (m) | beats LOS | beats PLOS | source: RMSE / sum abs(delta r_d) | target: RMSE / sum abs(delta r_d) |",
        "|---|---|---|---|---|---|",
    ]
    for sd in sorted(rmse):
        checks.append(
            f"| {sd} | {rmse[sd]:.3f} | {'yes' if rmse[sd] < los else 'NO'} | {'yes' if rmse[sd] < plos else 'NO'} | "
            f"{rm_s[sd]:.3f} / {tv_s[sd]:.2f} | {rmse[sd]:.3f} / {tv_t[sd]:.2f} |"
        )
    vals = np.array([rmse[k] for k in sorted(rmse)])
    summary_line = (
        f"DDPG (target) over {len(vals)} seeds: mean {vals.mean():.3f} m, std {vals.std(ddof=1) if len(vals) > 1 else 0:.3f} m, "
        f"min {vals.min():.3f}, max {vals.max():.3f}; LOS {los:.3f}, PLOS {plos:.3f}; "
        f"every seed beats LOS: {'yes' if (vals < los).all() else 'no'}."
    )
    gen_rows = [
        "| case | method | converged by 40 s | settling times (s), per seed |",
        "|---|---|---|---|",
    ]
    for (meth, case), (ok, n, ts) in gen.items():
        gen_rows.append(
            f"| {case} | {meth} | {ok} of {n} | {', '.join('never' if t is None else f'{t:.1f}' for t in ts)} |"
        )
    seed0 = min(policies)

    def fdir(variant):
        want = {
            "study": "formation",
            "fleet": next(iter(FLEETS)),
            "variant": variant,
            "seed": seed0,
        }
        d = next(
            p.parent
            for p in sorted((ev.out / "formation").glob("*/params.json"))
            if json.loads(p.read_text()) == want
        )
        return d.relative_to(a.out)

    f5, f4 = fdir("FACN + eq. (5)"), fdir("FACN alone")
    f_fmt = {m: "{:.1f}" for m in F_METRICS if m.endswith("_time_s")} | {
        "speed_command_total_variation": "{:.2f}",
        "communication_events": "{:.0f}",
    }
    cmd = "python experiments/reproduce.py " + " ".join(argv if argv is not None else sys.argv[1:])
    md = a.out / "report.md"
    md.write_text(
        "# usv_marl: the letter's results over seeds, with baselines and robustness\n\n"
        f"Command: `{cmd.strip()}` (`make reproduce`); commit `{commit}`{' (with uncommitted changes)' if dirty else ''}; "
        f"report written {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC (evaluation started {started:%H:%M}); "
        f"seeds {a.seeds}; default budget (`budget=fast`){'; extra overrides: ' + ' '.join(a.overrides) if a.overrides else ''}.\n\n"
        "Cells: mean ± std [95 % bootstrap CI of the mean] over seeds. With 3 seeds the percentile bootstrap CI "
        "is the range of the three values (docs/report.md): read it as a spread, not as a 95 % guarantee. "
        "Baselines are deterministic on a fixed scenario (n = 1). 'never': the event did not happen in the run.\n\n"
        "## Training: wall-clock per stage (s)\n\n"
        f"The whole curriculum (`python -m usv_marl.train +experiment=formation`) per seed, {how}. Stages found in the "
        "cache keep the wall-clock of the run that trained them.\n\n"
        + "\n".join(train_rows)
        + "\n\n"
        "## Table 1 (`paper_pf`): DDPG against the baselines, and the transfer\n\n"
        + table(
            t1,
            ["method"],
            PF_METRICS,
            {"settling_time_s": "{:.1f}", "command_total_variation": "{:.2f}"},
        )
        + "\n"
        + summary_line
        + "\n\n"
        + "\n".join(checks)
        + "\n\n"
        f"Fig. 3 (seed {seed0}): ![fig3]({f3.name})\n\n"
        "## Generalisation inside the training distribution (|y_e| < 0.5 m held by 40 s)\n\n"
        + "\n".join(gen_rows)
        + "\n\n"
        "## Beyond the letter: episodes of the training distribution\n\n"
        f"{DISTRIBUTION_EPISODES[0]} episodes of 60 s drawn from the PFACN's training distribution (seed "
        f"{DISTRIBUTION_EPISODES[1]}, the path fixed at 150 m; `experiments/reproduce_pf.py`), the same for every "
        "policy: the fraction that converges (|y_e| < 0.5 m held from 40 s at the latest), the median and 90th "
        "percentile of the RMSE after 25 s over the episodes, and how many end more than 2 m (`far`) and 5 m "
        "(`runaway`) off.\n\n"
        + (
            table(dist, ["method"], DIST_METRICS, {"far": "{:.1f}", "runaway": "{:.1f}"})
            if dist
            else "Not evaluated (no `evals/distribution`).\n"
        )
        + "\n"
        + algo_section
        + "## Robustness beyond the letter (`paper_pf`, y_e RMSE after 25 s, m)\n\n"
        + pivot(
            rob,
            "condition",
            "method",
            "cross_track_rmse_after_25s",
            ["DDPG", ENSEMBLE, "LOS", "PLOS", "ILOS", "ALOS", "CLOS"],
        )
        + "\n"
        "## Formation (`paper_formation`, Figs. 4-5) and 4 followers\n\n"
        "`formation_time_s` and `recovery_time_s` are the fleet's worst; `followers.i.formation_time_s` per follower "
        "(0: starboard, starts 10 m ahead; 1: port, starts 10 m behind).\n\n"
        + table(fo, ["fleet", "variant"], F_METRICS, f_fmt)
        + "\n"
        f"Fig. 4 (FACN alone, seed {seed0}): ![fig4]({f4}/fig4_facn_only.png)\n\n"
        f"Fig. 5 (FACN + potential, seed {seed0}): ![fig5]({f5}/fig5_formation.png)\n\n"
        f"The fleet: ![gif]({f5}/fleet.gif)\n\n"
        "Per-study CSV, markdown and plots: `tables/<study>/`; every run's metrics.json and params.json: `evals/<study>/`.\n"
    )
    print(md)
    return md


if __name__ == "__main__":
    main()
