"""The letter's Figs. 4 and 5 on ``paper_formation``: the FACN alone against the FACN with
the potential function of eq. (5), plus plug-and-play fleets of 4 and 6 followers with
the same shipped policies, written as a markdown report.

    python experiments/reproduce_formation.py [--out experiments/results/formation]
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path

from hydra import compose, initialize_config_dir

from usv_marl.evaluate import run
from usv_marl.metrics import formation_episodes_summary
from usv_marl.provenance import REPO_ROOT as ROOT
from usv_marl.provenance import cpu_model, git_commit
from usv_marl.studies import FLEETS, formation_episodes

# the held-out episodes of the shipped FACN's training distribution (rule DAMP's judge, results
# log 2026-12-25): 128 episodes drawn with seed 777, neither a training nor the validation seed
HELD_OUT_EPISODES, HELD_OUT_SEED = 128, 777
PRETRAINED = ROOT / "usv_marl/pretrained"


def fmt(x, f="{:.2f}"):  # times are multiples of the 0.05 s control period
    return "never" if x is None else f.format(x)


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "experiments/results/formation")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    rows = [
        "| fleet | variant | formation time (s) | recovery time (s) | max abs(alpha_e) after formed (deg) | speed-command TV (m/s) | communication events |",
        "|---|---|---|---|---|---|---|",
    ]
    results = {}
    # (label, overrides): the FACN alone (Fig. 4), with the damped eq. (5) (the default; Fig. 5)
    # and with the letter's eq. (5), undamped
    variants = {
        "FACN only": ["formation.potential=false"],
        "FACN + damped eq. (5)": [],
        "FACN + letter's eq. (5)": ["formation.potential_damping=false", "figures=false"],
    }
    runs = {}  # (fleet, variant) -> run folder
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        for fleet, ov in FLEETS.items():
            for variant, vov in variants.items():
                if fleet != "paper (2 followers)" and variant == "FACN only":
                    continue
                d = a.out / f"run{len(results)}"
                runs[fleet, variant] = d.name
                m = run(compose("evaluate", overrides=["scenario=paper_formation", *vov, *ov]), d)
                results[f"{fleet} / {variant}"] = {k: v for k, v in m.items() if k != "config"}
                rows.append(
                    f"| {fleet} | {variant} | {fmt(m['formation_time_s'])} | "
                    f"{fmt(m['recovery_time_s'])} | {fmt(m['max_alpha_error_after_formed_deg'], '{:.2f}')} | "
                    f"{m['speed_command_total_variation']:.2f} | {m['communication_events']} |"
                )
        # (potential, damping) per variant, on held-out episodes of the training distribution
        laws = dict(zip(variants, ((False, False), (True, True), (True, False))))
        held = []
        for variant, (potential, damping) in laws.items():
            alpha, dt = formation_episodes(
                str(PRETRAINED / "pfacn.pt"),
                str(PRETRAINED / "facn.pt"),
                HELD_OUT_EPISODES,
                HELD_OUT_SEED,
                potential,
                damping,
            )
            h = formation_episodes_summary(alpha, dt)
            results[f"held-out episodes / {variant}"] = h
            held.append(
                f"| {variant} | {h['settled']} of {h['follower_episodes']} | "
                f"{fmt(h['settle_time_median_s'])} | {fmt(h['settle_time_p90_s'])} | {h['band_exits']} |"
            )
    paper, four, six = list(FLEETS)
    damped = "FACN + damped eq. (5)"
    commit = git_commit(short=True)
    md = a.out / "report.md"
    md.write_text(
        "# Figs. 4 and 5 on `paper_formation`, and plug-and-play fleets\n\n"
        f"Command: `make reproduce-formation`, commit `{commit}`, {datetime.date.today().isoformat()}; "
        "policies: the shipped `usv_marl/pretrained/pfacn.pt` and `facn.pt`.\n\n"
        + "\n".join(rows)
        + "\n\n"
        f"## {HELD_OUT_EPISODES} held-out episodes of the FACN's training distribution\n\n"
        "The guided recipe's formation stage (`+experiment=guided`: 30 s, followers at +-90 deg 10 m "
        "out, starting [-10, 10] m along track from their slots, a random phase of the current), "
        f"drawn with seed {HELD_OUT_SEED}, on {cpu_model()}. Settled: |alpha_e| < 1 deg held from "
        "some t_s <= 25 s to the end; band exits: how often a follower leaves its band again "
        "after first entering it.\n\n"
        "| variant | settled | median t_s (s) | 90th percentile t_s (s) | band exits |\n"
        "|---|---|---|---|---|\n" + "\n".join(held) + "\n\n"
        "Damped eq. (5) (the default; docs/model.md): inside the 1 deg band u_d = u_c + zeta_u(alpha_e) "
        "- (rho_d / |sin alpha_d|) alpha_e_dot; the letter's: u_c + zeta_u(alpha_e).\n\n"
        f"Fig. 4 (FACN alone): ![fig4]({runs[paper, 'FACN only']}/fig4_facn_only.png)\n\n"
        f"Fig. 5 (FACN + damped eq. (5)): ![fig5]({runs[paper, damped]}/fig5_formation.png)\n\n"
        f"The fleet: ![gif]({runs[paper, damped]}/fleet.gif)\n\n"
        f"4 followers: ![4]({runs[four, damped]}/fig5_formation.png)\n\n"
        f"6 followers: ![6]({runs[six, damped]}/fig5_formation.png)\n\n"
        "The 6-follower fleet (the camera follows the fleet; rings are the slots): "
        f"![gif6]({runs[six, damped]}/fleet.gif)\n"
    )
    (a.out / "results.json").write_text(json.dumps(results, indent=2, default=str))
    print(md)
    return md


if __name__ == "__main__":
    main()
