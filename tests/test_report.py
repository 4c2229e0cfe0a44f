"""usv_marl.report: grouping, statistics, outputs and CLI errors on synthetic run trees."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from usv_marl.report import aggregate, main, parse_override, write_report

ROOT = Path(__file__).resolve().parents[1]

# cross_track_rmse_after_25s per seed: los mean 2, std 1; plos mean 1, std sqrt(0.75)
XTE = {"los": [1.0, 2.0, 3.0], "plos": [0.5, 0.5, 2.0]}
# settling_time_s: null and inf are missing, not averaged
SETTLE = {"los": [10.0, None, math.inf], "plos": [4.0, 6.0, 8.0]}


def write_job(
    job: Path, overrides: list[str] | None, metrics: dict, params: dict | None = None
) -> Path:
    """A Hydra-like job folder: .hydra/overrides.yaml, metrics.json, optional params.json."""
    job.mkdir(parents=True, exist_ok=True)
    if overrides is not None:
        (job / ".hydra").mkdir(exist_ok=True)
        (job / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    (job / "metrics.json").write_text(json.dumps(metrics))
    if params is not None:
        (job / "params.json").write_text(json.dumps(params))
    return job


def pf_metrics(g: str, seed: int) -> dict:
    return {
        "cross_track_rmse_after_25s": XTE[g][seed],
        "settling_time_s": SETTLE[g][seed],
        "reached": seed != 0,  # bool -> 0/1
        "guidance": g,  # a string: not a metric
        "followers": [{"formation_time_s": 5.0 + seed}, {"formation_time_s": None}],
        "config": {"seed": seed, "sim": {"dt": 0.05}},  # the resolved config: not metrics
    }


@pytest.fixture
def multirun(tmp_path: Path) -> Path:
    """multirun/<k>_<guidance>/ for 3 seeds of los and plos (Hydra overrides)."""
    root = tmp_path / "multirun"
    k = 0
    for g in ("plos", "los"):
        for seed in range(3):
            write_job(
                root / f"{k}_{g}",
                [f"guidance={g}", f"seed={seed}", "threads=2", "+experiment=pf"],
                pf_metrics(g, seed),
            )
            k += 1
    return root


def row(rows: list[dict], metric: str, **setting) -> dict:
    (r,) = [
        r
        for r in rows
        if r["metric"] == metric and all(r["setting"].get(k) == v for k, v in setting.items())
    ]
    return r


def test_means_std_and_ci(multirun: Path):
    rows = aggregate(multirun, resamples=2000)
    xte = [r for r in rows if r["metric"] == "cross_track_rmse_after_25s"]
    assert [r["setting"] for r in xte] == [
        {"experiment": "pf", "guidance": "los"},
        {"experiment": "pf", "guidance": "plos"},
    ]
    for r, g in zip(xte, ("los", "plos")):
        vals = XTE[g]
        assert r["n_valid"] == 3 and r["n_missing"] == 0 and r["n_runs"] == 3
        assert r["mean"] == pytest.approx(sum(vals) / 3)
        assert r["ci_method"] == "bootstrap"
        assert min(vals) <= r["ci_low"] <= r["mean"] <= r["ci_high"] <= max(vals)
        assert r["ci_low"] < r["ci_high"]
        assert sorted(r["values"]) == sorted(vals)
    assert xte[0]["std"] == pytest.approx(1.0)
    assert xte[1]["std"] == pytest.approx(math.sqrt(0.75))


def test_missing_values_counted_and_single_value_ci(multirun: Path):
    rows = aggregate(multirun, resamples=500)
    los = row(rows, "settling_time_s", guidance="los")
    assert (los["n_runs"], los["n_valid"], los["n_missing"]) == (3, 1, 2)
    assert los["mean"] == los["ci_low"] == los["ci_high"] == 10.0
    assert los["std"] is None and los["ci_method"] == "single value"
    plos = row(rows, "settling_time_s", guidance="plos")
    assert (plos["n_valid"], plos["n_missing"], plos["mean"], plos["std"]) == (3, 0, 6.0, 2.0)
    never = row(rows, "followers.1.formation_time_s", guidance="los")
    assert (never["n_valid"], never["n_missing"], never["mean"], never["ci_method"]) == (
        0,
        3,
        None,
        "",
    )


def test_nested_flattened_bools_and_non_metrics(multirun: Path):
    rows = aggregate(multirun, resamples=200)
    names = list(dict.fromkeys(r["metric"] for r in rows))
    assert names == [
        "cross_track_rmse_after_25s",
        "settling_time_s",
        "reached",
        "followers.0.formation_time_s",
        "followers.1.formation_time_s",
    ]
    assert row(rows, "followers.0.formation_time_s", guidance="los")["mean"] == pytest.approx(6.0)
    assert row(rows, "reached", guidance="plos")["mean"] == pytest.approx(2 / 3)


def test_metric_filter_and_by(multirun: Path):
    rows = aggregate(
        multirun, by=["guidance"], metrics=["followers.*.formation_time_s"], resamples=200
    )
    assert {r["metric"] for r in rows} == {
        "followers.0.formation_time_s",
        "followers.1.formation_time_s",
    }
    assert [r["label"] for r in rows[:2]] == ["guidance=los", "guidance=plos"]
    pooled = aggregate(multirun, by=[], metrics=["cross_track_rmse_after_25s"], resamples=200)
    assert len(pooled) == 1 and pooled[0]["label"] == "all" and pooled[0]["n_valid"] == 6
    assert pooled[0]["mean"] == pytest.approx(1.5)


def test_n1_setting_and_params_json(tmp_path: Path):
    root = tmp_path / "runs"
    for i, (lr, v) in enumerate([(0.001, 1.0), (0.001, 3.0), (0.01, 7.0)]):
        write_job(root / f"r{i}", None, {"score": v}, params={"lr": lr, "seed": i})
    # params.json wins over the Hydra overrides of the same folder
    write_job(root / "r3", ["lr=0.5", "seed=9"], {"score": 5.0}, params={"lr": 0.01})
    rows = aggregate(root, resamples=1000)
    assert [(r["setting"], r["n_valid"], r["mean"]) for r in rows] == [
        ({"lr": 0.001}, 2, 2.0),
        ({"lr": 0.01}, 2, 6.0),
    ]
    (pooled,) = aggregate(root, ignore=["seed", "lr"], resamples=10)
    assert pooled["n_valid"] == 4 and pooled["label"] == "all"
    solo = aggregate(root / "r0", resamples=10)
    assert len(solo) == 1 and solo[0]["ci_method"] == "single value" and solo[0]["std"] is None
    assert solo[0]["ci_low"] == solo[0]["ci_high"] == solo[0]["mean"] == 1.0


def test_overrides_parsing_and_parent_overrides(tmp_path: Path):
    assert parse_override("+experiment=pf_target") == ("experiment", "pf_target")
    assert parse_override("++sim.dt=0.05") == ("sim.dt", 0.05)
    assert parse_override("figures=false") == ("figures", False)
    assert parse_override("guidance.checkpoint='a=b.pt'") == ("guidance.checkpoint", "a=b.pt")
    # a metrics.json below a job folder takes the job's overrides
    job = write_job(tmp_path / "m" / "0", ["guidance=ilos", "seed=0"], {"x": 1.0})
    write_job(job / "sub", None, {"x": 3.0})
    (r,) = aggregate(tmp_path / "m", resamples=100)
    assert (
        r["setting"] == {"guidance": "ilos"} and r["n_valid"] == 2 and r["runs"] == ["0", "0/sub"]
    )


def test_train_summary_runs(tmp_path: Path):
    """A train job folder has train_summary.json; its stage folders' metrics.json are not counted again."""
    root = tmp_path / "multirun"
    for seed, v in enumerate([0.2, 0.4]):
        job = root / str(seed)
        stage = job / "runs" / "stages" / f"pf_target-{seed}"
        write_job(stage, None, {"cross_track_rmse_after_25s": 9.0})
        (job / ".hydra").mkdir(parents=True)
        (job / ".hydra" / "overrides.yaml").write_text(f"- +experiment=pf_target\n- seed={seed}\n")
        summary = {
            "stages": [
                {
                    "name": "pf_target",
                    "dir": str(stage),
                    "metrics": {"cross_track_rmse_after_25s": v},
                }
            ]
        }
        (job / "train_summary.json").write_text(json.dumps(summary))
    (r,) = aggregate(root, resamples=100)
    assert (
        r["setting"] == {"experiment": "pf_target"}
        and r["n_valid"] == 2
        and r["mean"] == pytest.approx(0.3)
    )


def test_deterministic(multirun: Path, tmp_path: Path):
    a, b = aggregate(multirun), aggregate(multirun)
    assert a == b
    write_report(a, tmp_path / "a", tensorboard=False)
    write_report(b, tmp_path / "b", tensorboard=False)
    for f in ("report.csv", "report.md"):
        assert (tmp_path / "a" / f).read_text() == (tmp_path / "b" / f).read_text()
    assert aggregate(multirun, seed=1, resamples=300) == aggregate(multirun, seed=1, resamples=300)


def test_outputs(multirun: Path, tmp_path: Path):
    out = tmp_path / "out"
    assert main([str(multirun), "--out", str(out), "--resamples", "500"]) == 0
    with (out / "report.csv").open() as f:
        table = list(csv.DictReader(f))
    assert len(table) == 2 * 5  # 2 settings x 5 metrics
    assert list(table[0])[:3] == ["setting", "experiment", "guidance"]
    first = table[0]
    assert (first["guidance"], first["metric"], first["n_valid"], first["mean"], first["std"]) == (
        "los",
        "cross_track_rmse_after_25s",
        "3",
        "2.0",
        "1.0",
    )
    solo = next(t for t in table if t["metric"] == "settling_time_s" and t["guidance"] == "los")
    assert (solo["std"], solo["ci_method"], solo["n_missing"]) == ("", "single value", "2")
    md = (out / "report.md").read_text()
    assert "## cross_track_rmse_after_25s" in md
    assert "| pf | los | 2 ± 1 [" in md and "(n=3) |" in md
    assert "10 (n=1, single run: no CI, 2 missing)" in md
    png = out / "cross_track_rmse_after_25s.png"
    assert png.read_bytes()[:4] == b"\x89PNG"
    events = sorted((out / "tb").rglob("events.out.tfevents.*"))
    runs = {e.parent.name for e in events if e.parent != out / "tb"}
    assert runs == {"000-experiment=pf,_guidance=los", "001-experiment=pf,_guidance=plos"}
    assert any(b"hparams" in e.read_bytes() for e in events)
    # a second report replaces the TensorBoard runs instead of adding to them
    assert (
        main([str(multirun), "--out", str(out), "--resamples", "50", "--plot-metric", "reached"])
        == 0
    )
    assert len(sorted((out / "tb").rglob("events.out.tfevents.*"))) == len(events)
    assert (out / "reached.png").is_file()


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "usv_marl.report", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )


def test_cli_errors(tmp_path: Path):
    bad = write_job(tmp_path / "bad" / "0", ["seed=0"], {}) / "metrics.json"
    bad.write_text("{not json")
    (tmp_path / "empty").mkdir()
    cases = {
        str(tmp_path / "missing"): str(tmp_path / "missing"),
        str(tmp_path / "empty"): "no metrics.json",
        str(tmp_path / "bad"): str(bad),
    }
    for d, needle in cases.items():
        p = run_cli(d)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2, p.stderr
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in p.stderr, p.stderr
    bad.write_text("[1, 2]")
    assert main([str(tmp_path / "bad")]) == 2
    write_job(tmp_path / "ok", None, {"x": 1.0})
    assert main([str(tmp_path / "ok"), "--metric", "nope"]) == 2
    assert main([str(tmp_path / "ok"), "--by", "guidance"]) == 2


def test_bootstrap_ci_many_runs(tmp_path: Path):
    """With 12 runs the interval is inside (min, max), around the mean, and near mean +- 1.96 sem."""
    for i in range(12):
        write_job(tmp_path / "r" / f"s{i}", [f"seed={i}"], {"score": float(i)})
    (r,) = aggregate(tmp_path / "r")
    assert r["mean"] == pytest.approx(5.5) and r["std"] == pytest.approx(math.sqrt(13.0))
    assert 0.0 < r["ci_low"] < 5.5 < r["ci_high"] < 11.0
    half = 1.96 * math.sqrt(13.0 * 11 / 12) / math.sqrt(12)  # the bootstrap uses the ddof=0 spread
    assert r["ci_low"] == pytest.approx(5.5 - half, abs=0.3) and r["ci_high"] == pytest.approx(
        5.5 + half, abs=0.3
    )
