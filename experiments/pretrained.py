"""``make pretrained``: the shipped PFACN, a seed ensemble of the default curriculum.

    python experiments/pretrained.py [--seeds 0 1 2] [--jobs 2] [--out usv_marl/pretrained/pfacn.pt] [--reuse]

1. **Train** ``+experiment=pf_target`` (pf_source -> pf_target, default budget) for every
   seed: one Hydra multirun of ``usv_marl.train`` (``--jobs`` parallel jobs of one thread
   each on the joblib launcher), from scratch (``cache=false``) unless ``--reuse``.
2. **Ensemble** the seeds' target policies: one ensemble checkpoint whose r_d is the mean of
   the members' (``EnsembleActor``; docs/training.md says why), with its card: this command,
   the commit, each member's own training command, stage folder and metrics, and the
   ensemble's metrics on ``paper_pf``. ``--out`` gets the ``.pt`` and a ``.json`` card.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hydra import compose, initialize_config_dir  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from usv_marl.agents.checkpoint import atomic_save  # noqa: E402
from usv_marl.agents.guidance import pf_ensemble_payload  # noqa: E402
from usv_marl.evaluate import run  # noqa: E402
from usv_marl.train import _git_commit  # noqa: E402

EXPERIMENT = "pf_target"


def train(seeds: list[int], jobs: int, runs: str, sweep: Path, reuse: bool, extra: list[str]) -> dict[int, dict]:
    """The PF curriculum for every seed (one multirun, one thread per job); {seed: train_summary}."""
    cmd = [sys.executable, "-m", "usv_marl.train", "-m", f"+experiment={EXPERIMENT}", f"seed={','.join(map(str, seeds))}",
           "threads=1", f"runs_dir={runs}", f"hydra.sweep.dir={sweep}", "progress=false", *extra]  # fmt: skip
    if not reuse:
        cmd.append("cache=false")
    if jobs > 1:
        cmd += ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={jobs}"]
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, cwd=ROOT, check=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    out = {}
    for f in sweep.glob("*/train_summary.json"):
        out[int(OmegaConf.load(f.parent / ".hydra" / "config.yaml").seed)] = json.loads(f.read_text())
    missing = set(seeds) - set(out)
    if missing:
        raise SystemExit(f"pretrained: no train_summary.json for seeds {sorted(missing)} under {sweep}")
    return out


def paper_pf_metrics(checkpoint: Path) -> dict:
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("evaluate", overrides=["scenario=paper_pf", "guidance=ddpg", f"guidance.checkpoint={checkpoint}", "figures=false"])
        m = run(cfg, Path(tempfile.mkdtemp(prefix="pretrained-eval-")))
    return {k: v for k, v in m.items() if isinstance(v, (int, float, str)) or v is None}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--jobs", type=int, default=2, help="training jobs at once (one thread each)")
    ap.add_argument("--out", default="usv_marl/pretrained/pfacn.pt")
    ap.add_argument("--runs", default="runs", help="runs_dir of the training jobs (stage folders, TensorBoard)")
    ap.add_argument("--reuse", action="store_true", help="reuse stages already trained for the same config")
    ap.add_argument("overrides", nargs="*", help="extra usv_marl.train overrides, e.g. budget=paper device=cuda")
    a = ap.parse_args(argv)
    if len(a.seeds) < 2:
        ap.error("--seeds: an ensemble needs two or more seeds")
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%d-%H%M%S")
    t0 = time.perf_counter()
    summaries = train(a.seeds, a.jobs, a.runs, ROOT / "outputs" / "pretrained" / stamp, a.reuse, a.overrides)
    wall = time.perf_counter() - t0
    members = []
    for s in a.seeds:
        last = summaries[s]["stages"][-1]
        members.append({"seed": s, "actor": last["actor"], "stages": summaries[s]["stages"], "metrics_paper_pf": last["metrics"],
                        "command": " ".join(["python -m usv_marl.train", f"+experiment={EXPERIMENT}", f"seed={s}", "threads=1",
                                             *a.overrides])})  # fmt: skip
    card = {
        "command": " ".join(["python experiments/pretrained.py", *(argv if argv is not None else sys.argv[1:])]),
        "kind": "seed ensemble: r_d is the mean of the members' r_d",
        "experiment": EXPERIMENT,
        "seeds": a.seeds,
        "git_commit": _git_commit(),
        "written_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "train_wall_s": wall,
        "members": members,
    }
    out = Path(a.out)
    atomic_save(pf_ensemble_payload([m["actor"] for m in members], {"card": json.dumps(card, default=str)}), out)
    card["metrics_paper_pf"] = paper_pf_metrics(out)  # the ensemble itself, as guidance=ddpg runs it
    ck = pf_ensemble_payload([m["actor"] for m in members], {"card": json.dumps(card, default=str)})
    atomic_save(ck, out)
    out.with_suffix(".json").write_text(json.dumps(card, indent=2, default=str))
    m = card["metrics_paper_pf"]
    print(f"{out}: {len(members)} members (seeds {a.seeds}); paper_pf cross_track_rmse_after_25s "
          f"{m['cross_track_rmse_after_25s']:.3f} m, command_total_variation {m['command_total_variation']:.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
