"""The evaluation CLI end to end: artefacts, public overrides, bad input, the baseline table."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
KEYS = [
    "cross_track_rmse_after_25s",
    "cross_track_rmse",
    "max_overshoot_m",
    "settling_time_s",
    "final_cross_track_m",
    "heading_error_final_deg",
    "surge_error_rmse",
    "yaw_rate_error_rmse",
    "tau_u_abs_max",
    "tau_r_abs_max",
    "saturation_fraction",
    "weight_norm_max",
    "command_total_variation",
    "mean_reward_target",
    "config",
]


def cli(*args, module="usv_marl.evaluate"):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True, text=True, env=env
    )


def test_evaluate_writes_metrics_series_and_figures(tmp_path):
    p = cli("scenario=paper_pf", "guidance=los", f"hydra.run.dir={tmp_path}")
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == str(tmp_path / "metrics.json")
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert all(k in m for k in KEYS)
    assert m["config"]["scenario"]["name"] == "paper_pf"
    for f in ("timeseries.npz", "timeseries.csv", "pf_run.png"):
        assert (tmp_path / f).stat().st_size > 0


def test_public_overrides(tmp_path):
    p = cli(
        "scenario.path.start=[0,0]",
        "scenario.path.end=[0,100]",
        "scenario.initial_pose=[-6,0,90]",
        "scenario.speed=1.2",
        "scenario.duration=20",
        "scenario.disturbance.enabled=false",
        "scenario.disturbance.scale=0.5",
        "scenario.uncertainty.enabled=false",
        "controller=pid",
        "seed=3",
        "figures=false",
        f"hydra.run.dir={tmp_path}",
    )
    assert p.returncode == 0, p.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    c = m["config"]
    assert (
        c["scenario"]["path"]["end"] == [0, 100]
        and c["controller"]["name"] == "pid"
        and c["seed"] == 3
    )
    assert m["duration_s"] == pytest.approx(20.0)
    # path to the east, vessel 6 m south of it = 6 m to starboard: y_e(0) = +6
    import numpy as np

    s = np.load(tmp_path / "timeseries.npz")
    assert s["y_e"][0] == pytest.approx(6.0, abs=1e-5) and abs(s["u"][-1] - 1.2) < 0.05


# the command end to end: a bad value (one line, exit 2) and Hydra's own unknown-option errors
@pytest.mark.parametrize(
    "override,key",
    [("sim.dt=-0.05", "sim.dt"), ("guidance=nope", "guidance"), ("scenario=nope", "scenario")],
)
def test_bad_input_is_one_clear_line(override, key, tmp_path):
    p = cli(override, f"hydra.run.dir={tmp_path}")
    assert p.returncode != 0
    assert "Traceback" not in p.stderr + p.stdout
    assert key in p.stderr, p.stderr
    if override.startswith(("guidance=", "scenario=")):
        assert "Available options" in p.stderr  # Hydra lists the known ones
    else:
        assert p.returncode == 2
        assert len([ln for ln in p.stderr.splitlines() if ln.strip()]) == 1, p.stderr


# every other bad value, through the same guarded run in this process (seconds, not a new
# interpreter each)
@pytest.mark.parametrize(
    "override,key",
    [
        ("scenario.duration=-1", "scenario.duration"),
        ("scenario.path.end=[0,0]", "scenario.path"),
        ("scenario.initial_pose=[0,nan,0]", "scenario.initial_pose"),
        ("vessel.tau_u_max=-3", "vessel.tau_u_max"),
        ("controller.nodes=0", "controller.nodes"),
        ("scenario.measurement_noise.y_e_std=-0.1", "scenario.measurement_noise.y_e_std"),
    ],
)
def test_bad_value_is_one_line_naming_the_key(override, key, evaluate_fails):
    code, err = evaluate_fails(override)
    assert code == 2 and err.startswith(f"usv_marl.evaluate: invalid config: {key}:"), err
    assert len(err.strip().splitlines()) == 1, err


@pytest.fixture(scope="module")
def baseline_sweep(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep")
    p = cli(
        "-m",
        "scenario=paper_pf",
        "guidance=los,plos,ilos,alos",
        "figures=false",
        f"hydra.sweep.dir={d}",
    )
    assert p.returncode == 0, p.stderr
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    q = subprocess.run(
        [sys.executable, str(ROOT / "experiments/compare_baselines.py"), str(d)],
        capture_output=True,
        text=True,
        env=env,
    )
    assert q.returncode == 0, q.stderr
    runs = {
        json.loads(f.read_text())["guidance"]: json.loads(f.read_text())
        for f in d.rglob("metrics.json")
    }
    return d, runs


def test_baseline_table_and_overlay(baseline_sweep):
    d, runs = baseline_sweep
    assert set(runs) == {"los", "plos", "ilos", "alos"}
    md = (d / "baselines.md").read_text()
    assert all(f"| {g} | rbf |" in md for g in runs)
    assert (d / "baselines_overlay.png").stat().st_size > 0


def test_integral_laws_remove_most_of_the_los_offset(baseline_sweep):
    _, r = baseline_sweep
    los = abs(r["los"]["final_cross_track_m"])
    assert los > 0.5  # the disturbance leaves LOS off the path
    for g in ("ilos", "alos"):
        assert abs(r[g]["final_cross_track_m"]) < 0.5 * los
        assert r[g]["cross_track_rmse_after_25s"] < 0.6 * r["los"]["cross_track_rmse_after_25s"]


def test_missing_ddpg_checkpoint_names_file_and_command(tmp_path):
    p = cli("guidance=ddpg", f"guidance.checkpoint={tmp_path}/none.pt", f"hydra.run.dir={tmp_path}")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert f"{tmp_path}/none.pt does not exist" in p.stderr and "usv_marl.train" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_measurement_noise_reaches_the_guidance_only(compose_eval, tmp_path):
    """Noise on y_e and psi changes the commands (the law sees it), not the recorded truth;
    the same noise seed repeats the run exactly, and zero noise is the noiseless run."""
    from usv_marl.evaluate import run

    ov = ["scenario=paper_pf", "guidance=los", "scenario.duration=30"]
    clean = run(compose_eval(*ov), tmp_path / "c")
    zero = run(compose_eval(*ov, "scenario.measurement_noise.seed=7"), tmp_path / "z")
    noisy = [
        run(
            compose_eval(
                *ov,
                "scenario.measurement_noise.y_e_std=0.5",
                "scenario.measurement_noise.psi_std_deg=2",
            ),
            tmp_path / f"n{i}",
        )
        for i in range(2)
    ]
    strip = lambda m: {k: v for k, v in m.items() if k != "config"}
    assert strip(clean) == strip(zero)
    assert strip(noisy[0]) == strip(noisy[1])
    assert noisy[0]["command_total_variation"] > 3 * clean["command_total_variation"]
    s = np.load(tmp_path / "n0" / "timeseries.npz")
    assert np.allclose(s["y_e"], s["y"], atol=1e-5)  # path (0,0) -> (100,0): the true y_e is y


def test_disturbance_phase_reaches_the_vessels(compose_eval, tmp_path):
    """scenario.disturbance.time_offset t0 shifts omega(t) to omega(t + t0): with the disturbance
    on it changes the run, with it off it changes nothing (it acts through omega only)."""
    from usv_marl.evaluate import run

    ov = ["scenario=paper_pf", "guidance=los", "scenario.duration=30"]
    strip = lambda m: {k: v for k, v in m.items() if k != "config"}
    on0 = run(compose_eval(*ov), tmp_path / "a")
    on100 = run(compose_eval(*ov, "scenario.disturbance.time_offset=100"), tmp_path / "b")
    # omega(100 s) - omega(0) is about 0.8 N south and 1.2 N west: LOS's steady offset moves with it
    assert abs(on100["final_cross_track_m"] - on0["final_cross_track_m"]) > 0.05
    off = ["scenario.disturbance.enabled=false"]
    assert strip(run(compose_eval(*ov, *off), tmp_path / "c")) == strip(
        run(compose_eval(*ov, *off, "scenario.disturbance.time_offset=100"), tmp_path / "d")
    )


def _train_cfg():
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR
    from usv_marl.config import register_configs

    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("train", overrides=["+experiment=pf_target"])


def test_episodes_of_the_training_distribution_lie_in_its_ranges():
    """draw_pf_episodes draws what conf/train.yaml documents (by the training env's reset), the
    same episodes for the same seed, other ones for another."""
    import torch

    from usv_marl.episodes import draw_pf_episodes
    from usv_marl.geometry import path_angle, path_errors
    from usv_marl.vessel import VesselState

    cfg = _train_cfg()
    ep = draw_pf_episodes(cfg, 256, 5, path_length=150.0)
    x, y, psi = ep["pose"]
    gamma = path_angle(ep["start"], ep["end"])
    z = torch.zeros_like(x)
    e = path_errors(VesselState(x, y, psi, z, z, z), ep["end"], gamma)
    assert torch.allclose((ep["end"] - ep["start"]).norm(dim=-1), torch.tensor(150.0))
    # every vessel starts at the start of its path
    assert torch.allclose(e.x_e, torch.tensor(-150.0), atol=1e-3)
    for v, (lo, hi) in (
        (ep["speed"], cfg.env.random_speed),
        (e.y_e, cfg.env.random_y_e),
        (torch.rad2deg(-e.psi_e), cfg.env.random_psi_deg),
        (ep["time_offset"], cfg.env.random_time_offset),
        (torch.rad2deg(gamma), cfg.env.random_path_angle_deg),
    ):
        assert lo - 1e-3 <= float(v.min()) and float(v.max()) <= hi + 1e-3
        assert float(v.max() - v.min()) > 0.8 * (hi - lo)  # spread over the range, not one value
    again, other = (
        draw_pf_episodes(cfg, 256, 5, path_length=150.0),
        draw_pf_episodes(cfg, 256, 6, path_length=150.0),
    )
    assert torch.equal(again["speed"], ep["speed"]) and not torch.equal(other["speed"], ep["speed"])


def test_a_batch_of_episodes_runs_as_each_alone_and_is_summarised(compose_eval):
    """The distribution sweep runs every episode in one batched simulate_pf: each vessel's run is
    the one it has alone (same start, pose, speed and phase of omega), and the summary counts
    convergence with the generalisation tests' criterion (pf_metrics' settling time <= 40 s)."""
    from usv_marl.config import GuidanceConfig
    from usv_marl.episodes import draw_pf_episodes
    from usv_marl.guidance import make_guidance
    from usv_marl.metrics import pf_episodes_summary, pf_metrics, take
    from usv_marl.rollout import BaselineGuidance, Plant, simulate_pf

    cfg = _train_cfg()
    sc = compose_eval("scenario=paper_pf").scenario
    ep = draw_pf_episodes(cfg, 3, 11, path_length=150.0)

    def sim(idx, phase=True):
        law = BaselineGuidance(make_guidance(GuidanceConfig(name="ilos")))
        return simulate_pf(
            Plant(cfg.vessel, cfg.controller, cfg.sim, sc.disturbance, sc.uncertainty),
            law,
            ep["start"][idx],
            ep["end"][idx],
            tuple(p[idx] for p in ep["pose"]),
            ep["speed"][idx],
            45.0,
            time_offset=ep["time_offset"][idx] if phase else 0.0,
        )

    batch = sim([0, 1, 2])
    for i in range(3):
        np.testing.assert_allclose(take(batch, i)["y_e"], take(sim([i]), 0)["y_e"], atol=1e-4)
    # each vessel's own phase of omega(t) reaches it (the episodes' phases lie 0-600 s apart)
    no_phase = sim([0, 1, 2], phase=False)
    assert all(
        np.abs(take(batch, i)["y_e"] - take(no_phase, i)["y_e"]).max() > 0.05 for i in range(3)
    )
    summ = pf_episodes_summary(batch, cfg.sim.dt)
    per = [pf_metrics(take(batch, i), cfg.sim.dt) for i in range(3)]
    assert (
        summ["episodes"] == 3
        and summ["per_episode"][1]["settling_time_s"] == per[1]["settling_time_s"]
    )
    assert summ["converged"] == sum(
        m["settling_time_s"] is not None and m["settling_time_s"] <= 40 for m in per
    )
    assert summ["rmse_after_25s_median"] == np.median(
        [m["cross_track_rmse_after_25s"] for m in per]
    )
    # (seed 11: ILOS settles at 22.3 and 31.5 s and ends 0.97 m off in the third)
    assert summ["converged"] == 2
    # `far` counts the episodes that end more than `far` metres off (2 m by default)
    assert summ["far"] == 0 and pf_episodes_summary(batch, cfg.sim.dt, far=0.5)["far"] == 1


def test_the_evaluate_command_imports_no_learning_library_before_it_needs_one():
    """A baseline run, or a bad setting, never loads TorchRL or tensordict (seconds of import:
    usv_marl.agents loads them on first use)."""
    code = (
        "import sys, usv_marl.evaluate; "
        "print(sorted(m for m in ('torchrl', 'tensordict') if m in sys.modules))"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert p.returncode == 0 and p.stdout.strip() == "[]", p.stdout + p.stderr
