"""Turn a multirun of ``usv_marl.evaluate`` into a markdown table and an overlay figure.

python -m usv_marl.evaluate -m scenario=paper_pf guidance=los,plos,ilos,alos,clos hydra.sweep.dir=DIR
python experiments/compare_baselines.py DIR      # writes DIR/baselines.md and DIR/baselines_overlay.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from usv_marl.plotting import plot_overlay

COLUMNS = [
    ("cross_track_rmse_after_25s", "y_e RMSE after 25 s (m)", "{:.3f}"),
    ("cross_track_rmse", "y_e RMSE (m)", "{:.3f}"),
    ("settling_time_s", "settling time, 0.5 m (s)", "{:.1f}"),
    ("max_overshoot_m", "overshoot (m)", "{:.2f}"),
    ("final_cross_track_m", "final y_e (m)", "{:.3f}"),
    ("mean_reward_target", "mean target reward", "{:.3f}"),
    ("command_total_variation", "sum abs(delta r_d) (rad/s)", "{:.3f}"),
    ("surge_error_rmse", "u_e RMSE (m/s)", "{:.4f}"),
    ("yaw_rate_error_rmse", "r_e RMSE (rad/s)", "{:.4f}"),
]


def load_runs(root: Path) -> list[tuple[dict, dict]]:
    runs = []
    for mf in sorted(root.rglob("metrics.json")):
        m = json.loads(mf.read_text())
        ts = mf.parent / "timeseries.npz"
        runs.append((m, dict(np.load(ts)) if ts.exists() else {}))
    if not runs:
        raise SystemExit(f"compare_baselines: no metrics.json under {root}")
    return runs


def markdown_table(runs: list[tuple[dict, dict]]) -> str:
    head = "| guidance | controller | " + " | ".join(c[1] for c in COLUMNS) + " |"
    sep = "|" + "---|" * (len(COLUMNS) + 2)
    rows = []
    for m, _ in runs:
        cells = [("never" if m.get(k) is None else f.format(m[k])) for k, _, f in COLUMNS]
        rows.append(f"| {m['guidance']} | {m['controller']} | " + " | ".join(cells) + " |")
    return "\n".join([head, sep, *rows])


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path)
    a = ap.parse_args(argv)
    runs = load_runs(a.root)
    sc = runs[0][0]["config"]["scenario"]
    table = markdown_table(runs)
    fig = plot_overlay(
        {f"{m['guidance']}+{m['controller']}": s for m, s in runs if s},
        sc["path"]["start"],
        sc["path"]["end"],
        a.root / "baselines_overlay.png",
        f"scenario {sc['name']}",
    )
    md = a.root / "baselines.md"
    md.write_text(f"# Baselines on `{sc['name']}`\n\n{table}\n\n![overlay]({fig.name})\n")
    print(md)
    return md


if __name__ == "__main__":
    main()
