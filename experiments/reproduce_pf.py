"""The letter's Table 1 and Fig. 3 on ``paper_pf``: DDPG (the shipped PFACN, or --checkpoint)
against LOS and PLOS (and ILOS, ALOS), written as a markdown report with figures.

    python experiments/reproduce_pf.py [--out experiments/results/pf] [--checkpoint PATH]
                                       [--episodes 64] [--episode-seed 2026]

Beyond the letter, every law also runs ``--episodes`` episodes of 60 s drawn from the PFACN's
default training distribution (``draw_pf_episodes``: the training env's own draws, with a seed of
their own, the path fixed at 150 m), and the report says how many converge, as the generalisation
tests judge it (|y_e| < 0.5 m held from 40 s at the latest), with the spread of their RMSE after
25 s. The extra overrides apply to Table 1; in those episodes the phase of omega(t) and the initial
state are the episodes' own.
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from hydra import compose, initialize_config_dir

from usv_marl.evaluate import run
from usv_marl.plotting import plot_figure3
from usv_marl.provenance import REPO_ROOT as ROOT
from usv_marl.provenance import git_commit
from usv_marl.studies import distribution_run, training_episodes

LAWS = ["ddpg", "los", "plos", "ilos", "alos", "clos"]


def evaluate_all(out: Path, checkpoint: str | None, extra: list[str]) -> dict:
    res = {}
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        for g in LAWS:
            ov = [f"guidance={g}", "scenario=paper_pf", "figures=false", *extra]
            if g == "ddpg" and checkpoint:
                ov.append(f"guidance.checkpoint={checkpoint}")
            d = out / "runs" / g
            m = run(compose("evaluate", overrides=ov), d)
            res[g] = (m, dict(np.load(d / "timeseries.npz")))
    return res


def distribution_sweep(checkpoint: str | None, extra: list[str], n: int, seed: int) -> dict:
    """Every law on the same ``n`` episodes of the training distribution."""
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        ep = training_episodes(n, seed)
        res = {}
        for g in LAWS:
            ov = [f"guidance={g}", *extra]
            if g == "ddpg" and checkpoint:
                ov.append(f"guidance.checkpoint={checkpoint}")
            res[g] = distribution_run(ov, ep)
        return res


def distribution_figure(dist: dict, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for g, d in dist.items():
        r = np.sort([e["cross_track_rmse_after_25s"] for e in d["per_episode"]])
        ax.step(r, np.arange(1, len(r) + 1) / len(r), where="post", label=g)
    ax.set_xscale("log")
    ax.axvline(0.5, color="k", lw=0.8, ls=":")
    ax.set(
        xlabel="y_e RMSE after 25 s (m)",
        ylabel="fraction of episodes",
        title=f"{next(iter(dist.values()))['episodes']} episodes of the training distribution",
    )
    ax.legend(fontsize=8), ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "experiments/results/pf")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument(
        "--episodes", type=int, default=64, help="episodes of the training distribution per law"
    )
    ap.add_argument(
        "--episode-seed",
        type=int,
        default=2026,
        help="their seed (not a training or validation seed)",
    )
    ap.add_argument("overrides", nargs="*", help="extra Hydra overrides for every run")
    a = ap.parse_args(argv)
    if a.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {a.episodes}")
    a.out.mkdir(parents=True, exist_ok=True)
    res = evaluate_all(a.out, a.checkpoint, a.overrides)
    fig = plot_figure3(res, a.out / "fig3.png")
    dist = distribution_sweep(a.checkpoint, a.overrides, a.episodes, a.episode_seed)
    dfig = distribution_figure(dist, a.out / "fig_distribution.png")
    drows = [
        "| guidance | converged by 40 s | median settling time (s) | RMSE after 25 s, median / 90th percentile (m) | ended > 5 m off |",
        "|---|---|---|---|---|",
    ]
    for g, d in dist.items():
        st = "-" if d["settling_time_median_s"] is None else f"{d['settling_time_median_s']:.1f}"
        drows.append(
            f"| {g} | {d['converged']} of {d['episodes']} | {st} | {d['rmse_after_25s_median']:.3f} / "
            f"{d['rmse_after_25s_p90']:.3f} | {d['runaway']} |"
        )
    rows = [
        "| guidance | y_e RMSE after 25 s (m) | mean target reward | settling time (s) | overshoot (m) | sum abs(delta r_d) (rad/s) |",
        "|---|---|---|---|---|---|",
    ]
    for g, (m, _) in res.items():
        st = "never" if m["settling_time_s"] is None else f"{m['settling_time_s']:.1f}"
        rows.append(
            f"| {g} | {m['cross_track_rmse_after_25s']:.3f} | {m['mean_reward_target']:.3f} | {st} | "
            f"{m['max_overshoot_m']:.2f} | {m['command_total_variation']:.3f} |"
        )
    commit = git_commit(short=True)
    ck = a.checkpoint or "usv_marl/pretrained/pfacn.pt (shipped)"
    md = a.out / "report.md"
    md.write_text(
        "# Table 1 and Fig. 3 on `paper_pf`\n\n"
        f"Command: `make reproduce-pf` (`python experiments/reproduce_pf.py`), commit `{commit}`, "
        f"{datetime.date.today().isoformat()}. DDPG policy: `{ck}`.\n\n"
        "## Table 1: cross-track RMSE after 25 s and mean target reward\n\n"
        + "\n".join(rows)
        + "\n\n"
        f"## Fig. 3\n\n![fig3]({fig.name})\n\n"
        "## Beyond the letter: the training distribution\n\n"
        f"{a.episodes} episodes of 60 s drawn from the PFACN's training distribution (docs/training.md: speed, "
        "initial offset and heading, path angle, phase of omega(t); a 150 m path, so that no vessel reaches its "
        f"end), seed {a.episode_seed}, the same episodes for every law. Converged: |y_e| < 0.5 m held from 40 s "
        "at the latest to the end, as in the generalisation tests.\n\n" + "\n".join(drows) + "\n\n"
        f"![distribution]({dfig.name})\n"
    )
    (a.out / "table1.json").write_text(
        json.dumps({g: m for g, (m, _) in res.items()}, indent=2, default=str)
    )
    (a.out / "distribution.json").write_text(
        json.dumps(
            {"episodes": a.episodes, "seed": a.episode_seed, "laws": dist}, indent=2, default=str
        )
    )
    print(md)
    return md


if __name__ == "__main__":
    main()
