"""Sweeps (docs/sweeps.md): the launcher and sweeper configs compose, and joblib,
submitit_local, Ray and Optuna really run tiny training jobs side by side.

Each sweep is ``python -m usv_marl.train -m ...`` in a subprocess with a budget of a few
seconds per job. A Hydra callback (``SaveReturn`` below, added with
``+hydra.callbacks.save_return._target_=tests.test_sweeps.SaveReturn``) writes what each
job's task function returned, its pid and start/end times to ``<job dir>/return.json``, so
the tests check the returned metric itself and that the jobs overlapped in time.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hydra.experimental.callback import Callback

# the launcher yamls replace the plugins' configs of the same names; Hydra says so (docs/sweeps.md)
pytestmark = pytest.mark.filterwarnings(
    r"ignore:\s*'hydra/launcher/\w+' is validated against ConfigStore schema:UserWarning"
)

ROOT = Path(__file__).resolve().parents[1]
CONF_DIR = str(ROOT / "conf")

# a few seconds of training per job, and a 30 s evaluation (the metric needs t > 25 s);
# the launcher tests add budget.updates_per_step=1 (the Optuna test searches over it: a plain
# KEY=VALUE on the command line would fix it and take it out of the search space)
TINY = [
    "+experiment=pf_source",
    "budget.pf_frames=400",
    "budget.init_random_frames=200",
    "live_eval.points=1",
    "live_eval.gif=false",
    "budget.checkpoint_every_frames=400",
    "budget.num_envs=4",
    "algorithm.batch_size=32",
    "algorithm.hidden=[32,32]",
    "scenario.duration=30",
    "threads=1",
    "progress=false",
]
SEARCHED = {
    "algorithm.actor_lr",
    "algorithm.critic_lr",
    "budget.n_step",
    "budget.updates_per_step",
    "algorithm.sigma_init",
}
CALLBACK = "+hydra.callbacks.save_return._target_=tests.test_sweeps.SaveReturn"


class SaveReturn(Callback):
    """Writes the job's return value, status, pid and start/end times to return.json."""

    def on_job_start(self, config, **kwargs) -> None:
        self._t0 = time.time()

    def on_job_end(self, config, job_return, **kwargs) -> None:
        ok = job_return.status.name == "COMPLETED"
        out = {
            "status": job_return.status.name,
            "value": job_return._return_value if ok else repr(job_return._return_value),
            "pid": os.getpid(),
            "start": getattr(self, "_t0", None),
            "end": time.time(),
        }
        Path(config.hydra.runtime.output_dir, "return.json").write_text(json.dumps(out))


def plugin_missing(module: str, extra: str = "sweep") -> str | None:
    """Why the Hydra plugin ``hydra_plugins.<module>`` cannot be used here, or None."""
    try:
        importlib.import_module(f"hydra_plugins.{module}")
    except ImportError as e:
        return (
            f"hydra_plugins.{module} does not import ({e}); it comes with pip install -e .[{extra}]"
        )
    return None


def sweep(tmp_path: Path, *overrides: str, timeout: float = 240) -> Path:
    """Runs one multirun of tiny jobs under tmp_path; returns its sweep dir."""
    sweep_dir = tmp_path / "sweep"
    cmd = [
        sys.executable,
        "-m",
        "usv_marl.train",
        "-m",
        *TINY,
        f"runs_dir={tmp_path / 'runs'}",
        f"hydra.sweep.dir={sweep_dir}",
        CALLBACK,
        *overrides,
    ]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(
            os.pathsep
        ),
    }
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env, timeout=timeout)
    assert p.returncode == 0, (
        f"{' '.join(cmd)}\n--- stdout\n{p.stdout[-3000:]}\n--- stderr\n{p.stderr[-6000:]}"
    )
    return sweep_dir


def check_jobs(sweep_dir: Path, n: int, runs_dir: Path, parallel: bool) -> list[dict]:
    """Every job wrote its summary, returned a finite metric, and trained its own stage."""
    jobs = sorted(
        (d for d in sweep_dir.iterdir() if d.is_dir() and d.name.isdigit()),
        key=lambda d: int(d.name),
    )
    assert [d.name for d in jobs] == [str(i) for i in range(n)]
    rets, stage_dirs = [], []
    for d in jobs:
        summary = json.loads((d / "train_summary.json").read_text())
        ret = json.loads((d / "return.json").read_text())
        assert ret["status"] == "COMPLETED", ret
        assert isinstance(ret["value"], float) and math.isfinite(ret["value"]), ret
        last = summary["stages"][-1]
        assert ret["value"] == pytest.approx(last["metrics"]["cross_track_rmse_after_25s"])
        assert not last["skipped"] and Path(last["dir"]).parent == runs_dir / "stages"
        assert (Path(last["dir"]) / "stage.pt").is_file()
        stage_dirs.append(last["dir"])
        rets.append(ret)
    assert len(set(stage_dirs)) == n, stage_dirs  # no two jobs of the sweep share a stage dir
    if parallel:
        assert len({r["pid"] for r in rets}) == n
        assert max(r["start"] for r in rets) < min(r["end"] for r in rets), (
            "the jobs did not overlap in time"
        )
    return rets


# ------------------------------------------------------------------------ composition
def compose_hydra(*overrides: str):
    from hydra import compose, initialize_config_dir

    from usv_marl.config import register_configs

    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(
            "train", overrides=["+experiment=pf_target", *overrides], return_hydra_config=True
        )


@pytest.mark.parametrize(
    "launcher,target,keys",
    [
        (
            "joblib",
            "hydra_joblib_launcher.joblib_launcher.JoblibLauncher",
            ["n_jobs", "backend", "prefer", "timeout"],
        ),
        (
            "submitit_local",
            "hydra_submitit_launcher.submitit_launcher.LocalLauncher",
            ["submitit_folder", "timeout_min"],
        ),
        (
            "submitit_slurm",
            "hydra_submitit_launcher.submitit_launcher.SlurmLauncher",
            [
                "submitit_folder",
                "partition",
                "timeout_min",
                "cpus_per_task",
                "gpus_per_node",
                "mem_gb",
                "signal_delay_s",
                "max_num_timeout",
                "additional_parameters",
                "setup",
            ],
        ),
        ("ray", "hydra_ray_launcher.ray_launcher.RayLauncher", ["ray"]),
    ],
)
def test_launcher_configs_compose_complete(launcher, target, keys):
    from omegaconf import OmegaConf

    c = compose_hydra(f"hydra/launcher={launcher}").hydra.launcher
    assert c._target_ == f"hydra_plugins.{target}"
    raw = OmegaConf.to_container(c, resolve=False)
    for k in keys:
        assert k in raw, f"hydra/launcher={launcher} lacks {k}"
    if launcher.startswith("submitit"):
        assert raw["submitit_folder"].startswith("${hydra.sweep.dir}/"), raw["submitit_folder"]
    if launcher == "ray":
        # present (null) so the plugin does not put object_store_memory=75MB in ray.init(),
        # which ray.init() refuses when it joins an existing cluster (address set)
        assert raw["ray"]["init"] == {"address": None, "object_store_memory": None}
        assert raw["ray"]["remote"]["num_cpus"] == 1


def test_slurm_keys_override():
    c = compose_hydra(
        "hydra/launcher=submitit_slurm",
        "hydra.launcher.partition=gpu",
        "hydra.launcher.timeout_min=240",
        "hydra.launcher.cpus_per_task=8",
        "hydra.launcher.gpus_per_node=1",
        "hydra.launcher.mem_gb=32",
    ).hydra.launcher
    assert (c.partition, c.timeout_min, c.cpus_per_task, c.gpus_per_node, c.mem_gb) == (
        "gpu",
        240,
        8,
        1,
        32,
    )


@pytest.mark.skipif(
    plugin_missing("hydra_optuna_sweeper") is not None,
    reason=str(plugin_missing("hydra_optuna_sweeper")),
)
def test_optuna_sweeper_config_composes():
    s = compose_hydra(
        "hydra/sweeper=pf_optuna", "hydra.sweeper.n_trials=7", "hydra.sweeper.sampler.seed=5"
    ).hydra.sweeper
    assert (
        s._target_.endswith("OptunaSweeper") and s.sampler._target_ == "optuna.samplers.TPESampler"
    )
    assert (s.direction, s.n_trials, s.sampler.seed) == ("minimize", 7, 5)
    assert set(s.params) == SEARCHED


# ------------------------------------------------------------------------------ sweeps
@pytest.mark.skipif(
    plugin_missing("hydra_joblib_launcher") is not None,
    reason=str(plugin_missing("hydra_joblib_launcher")),
)
@pytest.mark.slow
def test_joblib_sweep_runs_jobs_in_parallel(tmp_path):
    d = sweep(
        tmp_path,
        "seed=0,1",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
        "budget.updates_per_step=1",
    )
    check_jobs(d, 2, tmp_path / "runs", parallel=True)
    # one TensorBoard run per job, named by its seed and overrides (usv_marl/dashboard.py)
    runs = sorted(
        str(e.parent.relative_to(tmp_path / "runs" / "tb"))
        for e in (tmp_path / "runs" / "tb").rglob("events.*")
    )
    assert len(runs) == 2 and [r.split("/")[2] for r in runs] == ["seed0", "seed1"], runs
    assert all(
        r.startswith("pf_source/ddpg/")
        and r.endswith("/pf_source")
        and "algorithm.batch_size=32" in r
        for r in runs
    )


@pytest.mark.skipif(
    plugin_missing("hydra_submitit_launcher") is not None,
    reason=str(plugin_missing("hydra_submitit_launcher")),
)
@pytest.mark.slow
def test_submitit_local_sweep(tmp_path):
    d = sweep(
        tmp_path,
        "seed=0,1",
        "hydra/launcher=submitit_local",
        "hydra.launcher.timeout_min=5",
        "budget.updates_per_step=1",
    )
    check_jobs(d, 2, tmp_path / "runs", parallel=True)
    logs = list((d / ".submitit").rglob("*_log.out"))
    assert len(logs) == 2, logs  # submitit's own logs stay inside the sweep dir


def _ray_missing() -> str | None:
    why = plugin_missing("hydra_ray_launcher", "ray")
    if why is None and importlib.util.find_spec("ray") is None:
        why = "hydra-ray-launcher is installed but ray is not; it comes with pip install -e .[ray]"
    return why


@pytest.mark.skipif(_ray_missing() is not None, reason=str(_ray_missing()))
@pytest.mark.slow
def test_ray_sweep_on_a_local_runtime(tmp_path):
    d = sweep(
        tmp_path,
        "seed=0,1",
        "hydra/launcher=ray",
        "budget.updates_per_step=1",
        "+hydra.launcher.ray.init.num_cpus=2",
        "+hydra.launcher.ray.init.include_dashboard=false",
    )
    check_jobs(d, 2, tmp_path / "runs", parallel=True)


@pytest.mark.skipif(
    plugin_missing("hydra_optuna_sweeper") is not None,
    reason=str(plugin_missing("hydra_optuna_sweeper")),
)
@pytest.mark.slow
def test_optuna_sweep_minimises_the_returned_metric(tmp_path):
    from omegaconf import OmegaConf

    d = sweep(
        tmp_path,
        "hydra/sweeper=pf_optuna",
        "hydra.sweeper.n_trials=2",
        "hydra.sweeper.n_jobs=1",
        "hydra.sweeper.sampler.seed=3",
        "budget.updates_per_step=choice(1,2)",
    )
    rets = check_jobs(d, 2, tmp_path / "runs", parallel=False)
    res = OmegaConf.load(d / "optimization_results.yaml")
    assert res.name == "optuna"
    assert set(res.best_params) == SEARCHED
    assert res.best_value == pytest.approx(min(r["value"] for r in rets))
    assert (
        res.best_params["budget.updates_per_step"] in (1, 2)
        and 1 <= res.best_params["budget.n_step"] <= 10
    )
    assert 1e-5 <= res.best_params["algorithm.actor_lr"] <= 1e-3
    best = next(i for i, r in enumerate(rets) if r["value"] == pytest.approx(res.best_value))
    # the best trial ran with those values
    cfg = OmegaConf.load(d / str(best) / ".hydra" / "config.yaml")
    assert cfg.algorithm.actor_lr == pytest.approx(res.best_params["algorithm.actor_lr"])
    assert cfg.budget.n_step == res.best_params["budget.n_step"]
