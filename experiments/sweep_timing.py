"""Wall-clock of a sweep whose jobs run side by side (hydra/launcher=joblib) against the
same jobs run one after the other (Hydra's basic launcher).

Both runs are ``python -m usv_marl.train -m +experiment=EXPERIMENT budget.pf_frames=FRAMES
seed=S0,S1 threads=THREADS ...``; the parallel one adds ``hydra/launcher=joblib
hydra.launcher.n_jobs=N_JOBS``. Each run has its own runs_dir and cache=false, so neither
reuses the other's stage checkpoints. Prints both times and their ratio, and writes them
(with every command, the machine's load average before each run and each job's own
training time) to a JSON file. docs/sweeps.md.

    python experiments/sweep_timing.py                      # pf_source, 8000 frames, seeds 0 1
    python experiments/sweep_timing.py --frames 2000 --repeat 2 --out /tmp/timing.json
    python experiments/sweep_timing.py --experiment pf_target -- budget.pf_transfer_frames=4000
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments/results/sweep_timing"


def run_sweep(mode: str, a, work: Path, extra: list[str]) -> dict:
    """One multirun (mode: 'serial' or 'parallel'); returns its timing record."""
    if work.exists():
        shutil.rmtree(work)
    threads = a.threads if mode == "parallel" else (a.serial_threads or a.threads)
    cmd = [
        sys.executable,
        "-m",
        "usv_marl.train",
        "-m",
        f"+experiment={a.experiment}",
        f"budget.pf_frames={a.frames}",
        "seed=" + ",".join(str(s) for s in a.seeds),
        f"threads={threads}",
        "progress=false",
        "cache=false",
        f"runs_dir={work / 'runs'}",
        f"hydra.sweep.dir={work / 'sweep'}",
        *extra,
    ]
    if mode == "parallel":
        cmd += ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={a.n_jobs}"]
    load = os.getloadavg()
    print(f"[{mode}] {' '.join(cmd[1:])}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        sys.exit(
            f"sweep_timing: the {mode} sweep failed (exit {p.returncode}):\n{p.stderr[-4000:]}"
        )
    jobs = []
    for d in sorted((work / "sweep").iterdir(), key=lambda d: d.name):
        if d.is_dir() and (d / "train_summary.json").is_file():
            stages = json.loads((d / "train_summary.json").read_text())["stages"]
            jobs.append(
                {
                    "job": d.name,
                    "train_wall_s": sum(float(s["metrics"].get("wall_s", 0.0)) for s in stages),
                    "cross_track_rmse_after_25s": stages[-1]["metrics"].get(
                        "cross_track_rmse_after_25s"
                    ),
                }
            )
    if len(jobs) != len(a.seeds):
        sys.exit(
            f"sweep_timing: the {mode} sweep wrote {len(jobs)} train_summary.json, expected {len(a.seeds)}"
        )
    return {
        "mode": mode,
        "wall_s": wall,
        "threads_per_job": threads,
        "loadavg_before": load,
        "command": cmd,
        "jobs": jobs,
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--experiment", default="pf_source", help="conf/experiment/NAME (default pf_source)"
    )
    ap.add_argument(
        "--frames", type=int, default=8000, help="budget.pf_frames of each job (default 8000)"
    )
    ap.add_argument(
        "--seeds", type=int, nargs="+", default=[0, 1], help="one job per seed (default 0 1)"
    )
    ap.add_argument(
        "--n-jobs", type=int, default=2, help="joblib's n_jobs in the parallel run (default 2)"
    )
    ap.add_argument("--threads", type=int, default=1, help="torch threads per job (default 1)")
    ap.add_argument(
        "--serial-threads",
        type=int,
        default=None,
        help="torch threads per job in the one-after-the-other run (default: --threads, the same jobs)",
    )
    ap.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="alternate the two runs this many times; the minimum counts",
    )
    ap.add_argument(
        "--work", type=Path, default=OUT / "runs", help="scratch folder for sweep and stage dirs"
    )
    ap.add_argument("--out", type=Path, default=OUT / "timing.json")
    ap.add_argument("overrides", nargs="*", help="more overrides for every job, after --")
    a = ap.parse_args(argv)
    runs = []
    for i in range(a.repeat):
        for mode in ("serial", "parallel") if i % 2 == 0 else ("parallel", "serial"):
            runs.append(run_sweep(mode, a, a.work / f"{mode}-{i}", a.overrides))
    serial = min(r["wall_s"] for r in runs if r["mode"] == "serial")
    parallel = min(r["wall_s"] for r in runs if r["mode"] == "parallel")
    result = {
        "experiment": a.experiment,
        "frames": a.frames,
        "seeds": a.seeds,
        "n_jobs": a.n_jobs,
        "overrides": a.overrides,
        "serial_s": serial,
        "parallel_s": parallel,
        "ratio_parallel_over_serial": parallel / serial,
        "speedup": serial / parallel,
        "cpu_count": os.cpu_count(),
        "machine": platform.platform(),
        "python": platform.python_version(),
        "runs": runs,
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=2))
    print(f"one after the other (basic launcher): {serial:.1f} s")
    print(f"side by side (joblib, n_jobs={a.n_jobs}):   {parallel:.1f} s")
    print(f"ratio parallel/serial: {parallel / serial:.2f} (speed-up {serial / parallel:.2f}x)")
    print(a.out)
    return result


if __name__ == "__main__":
    main()
