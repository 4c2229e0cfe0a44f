"""Formation: eq. (5), the switch, the one exchange of u_c, bad input, and the shipped FACN."""

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from usv_marl.rewards import formation_speed_command, potential_speed

ROOT = Path(__file__).resolve().parents[1]
D = math.pi / 180


def test_potential_function_eq5_values():
    rho = lambda a: 0.2 * (1 + math.cos(math.pi * (a - 1) / 4))
    phi = lambda a: a / math.sqrt(1 + a * a)
    a = torch.tensor([0.5, -0.5, 0.99, -0.2, 1.0, -1.5, 3.0, 0.0], dtype=torch.float64) * D
    z = potential_speed(a)
    expect = [
        -rho(0.5) * phi(0.5),
        rho(0.5) * phi(0.5),
        -rho(0.99) * phi(0.99),
        rho(0.2) * phi(0.2),
        0,
        0,
        0,
        0,
    ]
    assert torch.allclose(z, torch.tensor(expect, dtype=torch.float64), atol=1e-12)
    assert z[0] < 0  # ahead of the slot: slow down


def test_switch_after_eq5():
    a = torch.tensor([0.5 * D, 2.0 * D])
    u = formation_speed_command(a, torch.tensor([1.7, 1.7]), torch.tensor([1.0, 1.0]))
    assert u[1] == pytest.approx(1.7) and u[0] == pytest.approx(1.0 + float(potential_speed(a[:1])))


def test_u_c_is_exchanged_once_per_follower_and_burst_is_not_communicated():
    from usv_marl.envs.fleet import FleetConfig, FleetTask

    cfg = FleetConfig(
        task="formation",
        num_followers=3,
        speed=1.0,
        speed_burst={"start": 0.0, "end": 10.0, "speed": 1.3},
        potential_field=True,
        max_steps=50,
    )
    task = FleetTask(cfg, num_envs=2)
    task.reset()
    assert task.communication_events.tolist() == [[0, 1, 1, 1], [0, 1, 1, 1]]
    out = task.step(torch.ones(2, 4, dtype=task.dtype))
    assert task.last_command[0, 0] == pytest.approx(1.3)  # the leader bursts...
    # ...the followers still know only u_c = 1
    assert bool((task.scen.u_c_known[:, 1:] == 1.0).all())
    task.reset(mask=torch.tensor([True, False]))
    assert task.communication_events.tolist() == [[0, 2, 2, 2], [0, 1, 1, 1]]
    del out


def cli(*args):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "usv_marl.evaluate", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
    )


@pytest.mark.parametrize(
    "override,key",
    [
        ("scenario.followers=[]", "scenario.followers"),
        (
            "scenario.followers=[{offset: 10, alpha_d_deg: 0, start_along: 0}]",
            "scenario.followers[0].alpha_d_deg",
        ),
        (
            "scenario.followers=[{offset: 10, alpha_d_deg: 180, start_along: 0}]",
            "scenario.followers[0].alpha_d_deg",
        ),
        (
            "scenario.followers=[{offset: 10, alpha_d_deg: 90, start_along: 0},"
            "{offset: 10, alpha_d_deg: 90, start_along: 5}]",
            "scenario.followers[1]",
        ),
        ("formation.facn_checkpoint=/nonexistent/facn.pt", "/nonexistent/facn.pt"),
        ("scenario.leaves=[{follower: 2, t: 10}]", "scenario.leaves[0].follower"),
        ("scenario.leaves=[{follower: 0, t: -1}]", "scenario.leaves[0].t"),
    ],
)
def test_bad_formation_input_is_one_line(override, key, evaluate_fails):
    code, err = evaluate_fails("scenario=paper_formation", override)
    assert code == 2 and key in err and len(err.strip().splitlines()) == 1, err


def test_bad_formation_input_from_the_command_line(tmp_path):
    p = cli("scenario=paper_formation", "scenario.followers=[]", f"hydra.run.dir={tmp_path}")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "scenario.followers" in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    """The shipped PFACN and FACN on paper_formation and a 4-follower fleet (same policies)."""
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR
    from usv_marl.evaluate import run

    four = (
        "scenario.followers=[{offset: 10, alpha_d_deg: 60, start_along: 5},"
        "{offset: -10, alpha_d_deg: -60, start_along: -5},"
        "{offset: 20, alpha_d_deg: 120, start_along: -5},{offset: -20, alpha_d_deg: -120, start_along: 5}]"
    )
    out = {}
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        for name, ov in {
            "potential": [],
            "facn_only": ["formation.potential=false"],
            "four": [four],
        }.items():
            cfg = compose("evaluate", overrides=["scenario=paper_formation", "figures=false", *ov])
            out[name] = run(cfg, tmp_path_factory.mktemp(name))
    return out


def test_shipped_formation_forms_and_recovers(shipped):
    m = shipped["potential"]
    ahead = m["followers"][0]  # Follower1: starboard, starts 10 m ahead and waits for the leader
    assert ahead["formation_time_s"] is not None and ahead["formation_time_s"] <= 20.0
    assert m["recovery_time_s"] is not None and m["recovery_time_s"] <= 40.0  # both followers
    assert m["communication_events"] == 2 and all(
        f["communication_events"] == 1 for f in m["followers"]
    )


def test_both_followers_form_by_20s(shipped):
    # measured: Follower1 11.25 s, Follower2 (10 m behind) 17.25 s; the letter's curriculum: 1 of 3 seeds
    assert (
        shipped["potential"]["formation_time_s"] is not None
        and shipped["potential"]["formation_time_s"] <= 20.0
    )


@pytest.mark.xfail(
    strict=True,
    reason="measured miss: eq. (5) raises the shipped FACN's fleet-worst u_d total "
    "variation (the damped eq. (5), the default, 9.63, the letter's 8.97, vs 5.76 m/s alone; over the letter's "
    "3 seeds, its eq. (5) 17.9 vs 10.7): the switch at 1 deg adds steps of u_d "
    "where a smooth FACN hovers near the band's edge (docs/formation.md)",
)
def test_potential_lowers_the_speed_command_variation(shipped):
    assert (
        shipped["potential"]["speed_command_total_variation"]
        < shipped["facn_only"]["speed_command_total_variation"]
    )


def test_plug_and_play_four_followers_recover(shipped):
    m = shipped["four"]
    assert m["communication_events"] == 4
    assert m["recovery_time_s"] is not None and m["recovery_time_s"] <= 45.0
    formed = [f["formation_time_s"] for f in m["followers"]]
    assert sum(x is not None and x <= 25.0 for x in formed) >= 3


def test_plug_and_play_four_followers_all_form_by_25s(shipped):
    # measured: all four by 19.7 s, all recover by 30.0 s (31.1 s with the letter's eq. (5); the letter's 3
    # seeds: 1 of 3 by 25 s)
    m = shipped["four"]
    assert m["formation_time_s"] is not None and m["formation_time_s"] <= 25.0


def test_follower2_can_reach_its_slot_by_20s_at_full_thrust():
    """Feasibility of the 20 s goal: Follower2 (10 m behind, from rest) commanded the FACN's
    largest u_d = 2 m/s throughout, at the 30 N thrust limit, under LOS steering, is inside
    its 1 deg band before 20 s (measured 17.3 s, with the low-speed blend or without; 17.45 s under the
    PFACN shipped until 2026-12-25, 18.25 s without the blend; 17.5 s under the letter's
    ensemble). Seeds whose PFACN steers badly above its training speeds (1.5 m/s) miss it."""
    import numpy as np
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR
    from usv_marl.config import register_configs
    from usv_marl.formation import simulate_formation

    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("evaluate", overrides=["scenario=paper_formation", "figures=false"])
    full = lambda obs: torch.full(obs.shape[:-1], 2.0)
    s = simulate_formation(
        cfg.scenario, (cfg.sim, cfg.vessel, cfg.controller), full, "los", potential=False
    )
    inside = np.flatnonzero(np.abs(s["alpha_e"][:, 1]) * 180 / math.pi < 1.0)
    assert inside.size and s["t"][inside[0]] < 20.0, s["t"][inside[0]] if inside.size else None
    # the series records what saturates: "at the thrust limit" is tau_u = tau_u_max, held
    # while Follower2 is behind; r_d and tau_r stay inside their bounds for every vehicle
    T = len(s["t"])
    assert all(s[k].shape == (T, 3) for k in ("v", "r", "r_d", "tau_u", "tau_r"))
    catching_up = s["t"] < 10.0
    assert np.allclose(s["tau_u"][catching_up, 2], cfg.vessel.tau_u_max)
    assert np.abs(s["tau_r"]).max() <= cfg.vessel.tau_r_max + 1e-6
    assert np.abs(s["r_d"]).max() <= cfg.guidance.r_max + 1e-6


def test_a_follower_that_leaves_leaves_the_rest_in_formation(tmp_path):
    """Follower2 leaves at 12 s: Follower1's whole run is unchanged (no follower depends on
    another: each observes only the leader), the metrics judge Follower2 only while it was
    there, and the fleet's worst is over the followers that stayed."""
    import numpy as np
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR
    from usv_marl.evaluate import run

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        base = run(
            compose("evaluate", overrides=["scenario=paper_formation", "figures=false"]),
            tmp_path / "a",
        )
        left = run(
            compose(
                "evaluate",
                overrides=[
                    "scenario=paper_formation",
                    "figures=false",
                    "scenario.leaves=[{follower: 1, t: 12.0}]",
                ],
            ),
            tmp_path / "b",
        )
    a, b = np.load(tmp_path / "a" / "timeseries.npz"), np.load(tmp_path / "b" / "timeseries.npz")
    assert np.array_equal(a["alpha_e"][:, 0], b["alpha_e"][:, 0]) and np.array_equal(
        a["x"][:, :2], b["x"][:, :2]
    )
    assert left["followers"][0] == base["followers"][0]
    assert (
        left["followers"][1]["left_at_s"] == 12.0
        and left["followers"][1]["recovery_time_s"] is None
    )
    assert left["formation_time_s"] == base["followers"][0]["formation_time_s"] is not None
    assert left["recovery_time_s"] == base["followers"][0]["recovery_time_s"] is not None
