"""Seed statistics of the default PFACN curriculum (pf_source -> pf_target, budget=fast).

Trains ``--seeds`` one after the other, evaluates every stage's policy on ``paper_pf``
and writes a markdown table with the mean and standard deviation over seeds, beside the
baselines (measured in the same run).

    python experiments/pf_seeds.py --seeds 0 1 2 --out experiments/results/pf_seeds
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from hydra import compose, initialize_config_dir

from usv_marl.evaluate import run
from usv_marl.train import run_curriculum

ROOT = Path(__file__).resolve().parents[1]
KEYS = ("cross_track_rmse_after_25s", "command_total_variation", "mean_reward_target", "settling_time_s")


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--out", type=Path, default=ROOT / "experiments/results/pf_seeds")
    ap.add_argument("--runs-dir", default="runs")
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    per_seed, walls = {}, {}
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        base = {}
        for g in ("los", "plos", "ilos", "alos"):
            base[g] = run(compose("evaluate", overrides=[f"guidance={g}", "figures=false"]), a.out / "baselines" / g)
        for seed in a.seeds:
            cfg = compose("train", overrides=["+experiment=pf_target", f"seed={seed}", f"runs_dir={a.runs_dir}", "progress=false", *a.overrides])
            t0 = time.perf_counter()
            summary = run_curriculum(cfg, a.out / f"seed{seed}")
            walls[seed] = time.perf_counter() - t0
            per_seed[seed] = {}
            for st in summary["stages"]:
                m = run(compose("evaluate", overrides=["guidance=ddpg", f"guidance.checkpoint={st['actor']}", "figures=false"]),
                        a.out / f"seed{seed}" / st["name"])  # fmt: skip
                per_seed[seed][st["name"]] = {k: m[k] for k in KEYS}
    rows = ["| policy | y_e RMSE after 25 s (m) | sum abs(delta r_d) (rad/s) | mean target reward | beats LOS |", "|---|---|---|---|---|"]
    los = base["los"]["cross_track_rmse_after_25s"]
    for stage in ("pf_source", "pf_target"):
        v = {k: [per_seed[s][stage][k] for s in a.seeds] for k in KEYS[:3]}
        f = lambda xs: f"{statistics.mean(xs):.3f} +- {statistics.stdev(xs) if len(xs) > 1 else 0.0:.3f}"  # noqa: E731
        wins = sum(x < los for x in v["cross_track_rmse_after_25s"])
        rows.append(f"| DDPG {stage} ({len(a.seeds)} seeds) | {f(v['cross_track_rmse_after_25s'])} | "
                    f"{f(v['command_total_variation'])} | {f(v['mean_reward_target'])} | {wins}/{len(a.seeds)} |")  # fmt: skip
    for g, m in base.items():
        rows.append(f"| {g} | {m['cross_track_rmse_after_25s']:.3f} | {m['command_total_variation']:.3f} | {m['mean_reward_target']:.3f} | |")
    md = a.out / "report.md"
    md.write_text(
        "# PFACN over seeds (budget=fast)\n\n" + "\n".join(rows) + "\n\n"
        + "Per seed:\n\n```\n" + json.dumps(per_seed, indent=1) + "\n```\n\n"
        + "Wall-clock of the whole curriculum per seed (s): " + ", ".join(f"{s}: {w:.0f}" for s, w in walls.items()) + "\n"
    )
    print(md)
    return md


if __name__ == "__main__":
    main()
