"""No silent wrong results: a run gives finite, meaningful metrics or stops with one clear line."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tests.conftest import CONF_DIR

ROOT = Path(__file__).resolve().parents[1]


def cli(*args, module="usv_marl.evaluate"):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True, text=True, env=env
    )


def _job(tmp_path, capsys, *overrides):
    """usv_marl.evaluate's entry function in process: (exit status, stderr lines, out dir)."""
    from hydra import compose, initialize_config_dir

    from usv_marl.evaluate import job

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("evaluate", overrides=[*overrides, "figures=false"])
    out = tmp_path / "run"
    capsys.readouterr()
    try:
        job(cfg, out)
        code = 0
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err.strip().splitlines(), out


def test_a_control_period_beyond_the_stable_bound_is_refused_at_start(tmp_path, capsys):
    """The issue's first case: sim.dt=10 used to write a metrics.json of NaN that said it settled."""
    code, err, out = _job(tmp_path, capsys, "scenario=paper_pf", "sim.dt=10")
    assert code == 2 and len(err) == 1 and "sim.dt" in err[0] and "0.1 s" in err[0], err
    assert not out.exists() or not (out / "metrics.json").exists()
    code, _, _ = _job(tmp_path, capsys, "scenario=paper_pf", "sim.dt=0.1", "scenario.duration=2")
    assert code == 0  # the bound itself runs


def test_a_blow_up_inside_the_bound_stops_with_the_vessel_the_time_and_the_cause(tmp_path, capsys):
    """Stiffer gains than the letter's make dt = 0.1 s unstable: the always-on check stops the
    run at the step that produced the non-finite state, with one line, and writes nothing."""
    code, err, out = _job(
        tmp_path,
        capsys,
        "scenario=paper_pf",
        "sim.dt=0.1",
        "controller.K3=20",
        "scenario.duration=40",
    )
    assert code == 3 and len(err) == 1, err
    assert (
        "vessel 0" in err[0] and "t = " in err[0] and "sim.dt" in err[0] and "controller." in err[0]
    ), err
    assert not (out / "metrics.json").exists()


def test_the_core_names_the_vessel_that_went_non_finite():
    from usv_marl.config import (
        ControllerConfig,
        DisturbanceConfig,
        SimConfig,
        UncertaintyConfig,
        VesselConfig,
    )
    from usv_marl.core import NonFiniteStateError, make_core

    core = make_core(
        VesselConfig(),
        ControllerConfig(),
        SimConfig(),
        (3,),
        DisturbanceConfig(),
        UncertaintyConfig(),
    )
    core.reset(torch.tensor([0.0, math.nan, 0.0]), 0.0, 0.0)
    with pytest.raises(NonFiniteStateError, match=r"vessel 1 became non-finite at t = 0\.05 s"):
        core.step(1.0, 0.0)
    assert core.steps.eq(0).all()  # nothing was committed
    core.check_finite = False  # the benchmarks' switch: the same step then goes through
    core.step(1.0, 0.0)


def test_a_device_this_torch_lacks_is_one_line(tmp_path):
    """The issue's second case: device=cuda on a CPU-only torch was a traceback."""
    if torch.cuda.is_available():
        pytest.skip("this torch has CUDA")
    p = cli(
        "+experiment=pf_source", "device=cuda", f"hydra.run.dir={tmp_path}", module="usv_marl.train"
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    lines = p.stderr.strip().splitlines()
    assert (
        len(lines) == 1
        and lines[0].startswith("usv_marl.train: invalid config: device:")
        and "CUDA" in lines[0]
    )
    from usv_marl.config import ConfigError, check_device

    for bad in ("mps", "cuda:0", "tpu", "nonsense"):
        with pytest.raises(ConfigError, match="^sim.device: "):
            check_device(bad, "sim.device")
    check_device("cpu", "sim.device")


def test_metrics_not_defined_for_a_short_run_are_null_never_nan(tmp_path, capsys):
    code, _, out = _job(tmp_path, capsys, "scenario=paper_pf", "scenario.duration=20")
    assert code == 0
    m = json.loads(
        (out / "metrics.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} written")
    )
    assert m["cross_track_rmse_after_25s"] is None and m["cross_track_rmse"] > 0


def test_check_finite_metrics_finds_nested_nan():
    from usv_marl.cli import NonFiniteResult, check_finite_metrics

    check_finite_metrics({"a": 1.0, "b": None, "c": {"d": [1.0, 2.0]}, "e": "text"})
    with pytest.raises(NonFiniteResult, match=r"metric c\.d\.1 is nan"):
        check_finite_metrics({"a": 1.0, "c": {"d": [1.0, math.nan]}})


def test_a_multirun_records_the_failed_job_and_the_report_lists_it(tmp_path):
    """The good job's metrics are written; the bad one writes failed.json with its one line;
    the sweep ends with one line and status 1; the report averages only the good run and lists
    the failed one."""
    d = tmp_path / "sweep"
    p = cli(
        "-m",
        "scenario=paper_pf",
        "guidance=los",
        "sim.dt=0.05,10",
        "figures=false",
        "scenario.duration=30",
        f"hydra.sweep.dir={d}",
    )
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    assert "1 job(s) of the sweep" in p.stderr.strip().splitlines()[-1]
    failed = list(d.rglob("failed.json"))
    assert len(failed) == 1 and not (failed[0].parent / "metrics.json").exists()
    assert "sim.dt" in json.loads(failed[0].read_text())["error"]
    assert len(list(d.rglob("metrics.json"))) == 1
    from usv_marl.report import aggregate, find_failed, markdown

    rows = aggregate(d)
    rmse = next(r for r in rows if r["metric"] == "cross_track_rmse_after_25s")
    assert rmse["n_runs"] == 1 and math.isfinite(rmse["mean"])
    fl = find_failed(d)
    assert len(fl) == 1 and fl[0]["params"]["sim.dt"] == 10
    md = markdown(rows, failed=fl)
    assert "## Failed runs" in md and "failed runs: 1" in md
    r = cli(str(d), "--no-tensorboard", module="usv_marl.report")
    assert r.returncode == 0 and "1 failed run(s)" in r.stderr, r.stderr
