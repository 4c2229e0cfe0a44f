"""The damped eq. (5) (not in the letter; docs/model.md, "A damped eq. (5)"): inside the 1 deg
band a follower's u_d also subtracts its along-track speed relative to the leader, read from its
bearing rate as (rho_d / |sin alpha_d|) alpha_e_dot."""

import math

import pytest
import torch

from usv_marl.envs.fleet import FleetConfig, FleetTask
from usv_marl.geometry import bearing_errors, slot_damping_gain
from usv_marl.rewards import formation_speed_command, potential_speed
from usv_marl.vessel import VesselState

D = math.pi / 180


def _state(x, y, u, psi=0.0):
    t = lambda v: torch.tensor([float(v)], dtype=torch.float64)
    return VesselState(t(x), t(y), t(psi), t(u), t(0.0), t(0.0))


@pytest.mark.parametrize(
    "offset,alpha_d_deg", [(10, 90), (-10, -90), (10, 60), (20, 120), (-10, -135)]
)
@pytest.mark.parametrize("v_rel", [0.6, -0.3])
def test_the_gain_turns_the_bearing_rate_into_the_relative_speed(offset, alpha_d_deg, v_rel):
    """Leader and follower on parallel paths (north), the follower at its slot and v_rel faster:
    (rho_d / |sin alpha_d|) alpha_e_dot is v_rel, with its sign (ahead: alpha_e grows)."""
    a = alpha_d_deg * D
    rho = abs(offset) / abs(math.sin(a))
    leader = _state(0.0, 0.0, 1.0)
    follower = _state(rho * math.cos(a), rho * math.sin(a), 1.0 + v_rel)
    be = bearing_errors(leader, follower, torch.tensor([a], dtype=torch.float64), torch.zeros(1))
    assert float(be.alpha_e) == pytest.approx(0.0, abs=1e-12)  # at the slot
    k = slot_damping_gain(offset, alpha_d_deg)
    assert k == pytest.approx(rho / abs(math.sin(a)))
    assert k * float(be.alpha_e_dot) == pytest.approx(v_rel, rel=1e-9)


def test_a_slot_on_the_leaders_path_has_no_gain():
    assert slot_damping_gain(0.0, 90.0) == 0.0


def test_damping_acts_inside_the_band_only():
    a = torch.tensor([0.5 * D, 2.0 * D])
    u_drl, u_c, damp = (
        torch.tensor([1.7, 1.7]),
        torch.tensor([1.0, 1.0]),
        torch.tensor([-0.4, -0.4]),
    )
    u = formation_speed_command(a, u_drl, u_c, damp)
    assert u[0] == pytest.approx(1.0 + float(potential_speed(a[:1])) - 0.4)
    assert u[1] == pytest.approx(1.7)  # outside: the FACN's
    assert torch.equal(
        formation_speed_command(a, u_drl, u_c, None), formation_speed_command(a, u_drl, u_c)
    )


def _fleet(damping: bool, v_f: float, slots=((10.0, 90.0), (-10.0, -90.0)), leader_u_d=None):
    """u_d of followers 0.5 deg behind their slots (offset m, alpha_d deg) beside a leader
    heading north at 1 m/s, each moving v_f, while the FACN asks for 2 m/s; the leader's
    command with ``leader_u_d`` (leader_controlled)."""
    cfg = FleetConfig(
        task="formation",
        num_followers=len(slots),
        followers=[{"offset": o, "alpha_d_deg": a, "start_along": 0.0} for o, a in slots],
        potential_field=True,
        potential_damping=damping,
        leader_controlled=leader_u_d is not None,
    )
    task = FleetTask(cfg, num_envs=1)
    x, y = [0.0], [0.0]
    for off, a in slots:
        b = math.radians(a) + math.copysign(0.5 * D, a)  # 0.5 deg behind the slot
        rho = abs(off) / abs(math.sin(math.radians(a)))
        x.append(rho * math.cos(b))
        y.append(rho * math.sin(b))
    x, y = torch.tensor([x]), torch.tensor([y])
    path = torch.tensor([[[0.0, 0.0], [200.0, 0.0]]]) + torch.stack(
        (torch.zeros_like(y), torch.tensor([[0.0] + [o for o, _ in slots]])), -1
    ).reshape(1, -1, 1, 2)
    u = torch.tensor([[1.0] + [v_f] * len(slots)])
    task.reset_to((x, y, torch.zeros_like(x)), path, 0, 1.0, velocity=(u, 0.0, 0.0))
    action = torch.full((1, 1 + len(slots)), 2.0, dtype=task.dtype)
    if leader_u_d is not None:
        action[0, 0] = leader_u_d
    task.step(action)
    return task.last_command[0]


@pytest.mark.parametrize("slots", [((10.0, 90.0), (-10.0, -90.0)), ((10.0, 60.0), (-20.0, -135.0))])
def test_a_follower_closing_fast_inside_the_band_is_told_to_ease_off(slots):
    """0.4 m/s faster than the leader, 0.5 deg behind: the letter's eq. (5) says speed up, the
    damped one subtracts the 0.4 m/s closing speed (read through each slot's own gain)."""
    letter, damped = _fleet(False, 1.4, slots)[1:], _fleet(True, 1.4, slots)[1:]
    assert bool((letter > 1.0).all())  # u_c + zeta_u(-0.5 deg) > u_c
    assert torch.allclose(damped, letter - 0.4, atol=0.01)  # 0.5 deg off the slot: not exact


def test_the_damped_command_stays_within_the_action_bounds():
    assert bool((_fleet(True, 3.0)[1:] == 0.0).all())  # 2 m/s faster: at most a stop
    assert bool((_fleet(True, 0.0)[1:] == 2.0).all())  # at rest behind a 1 m/s leader: u_max


@pytest.mark.parametrize("damping", [False, True])
def test_a_controlled_leader_keeps_its_own_command(damping):
    assert float(_fleet(damping, 1.0, leader_u_d=1.8)[0]) == pytest.approx(1.8)


def test_damping_needs_the_potential_field():
    with pytest.raises(ValueError, match="potential_damping"):
        FleetConfig(task="formation", num_followers=2, potential_damping=True)
    with pytest.raises(ValueError, match="potential_damping"):
        FleetConfig(task="path_following", potential_field=True, potential_damping=True)


def test_formation_episodes_summary_counts_settling_and_exits():
    """Three follower-episodes at dt = 1 s: one enters at 2 s and stays; one enters, leaves
    and re-enters for good at 5 s (one exit); one never settles."""
    import numpy as np

    from usv_marl.metrics import formation_episodes_summary

    deg = [
        [5, 0.5, 0.5, 0.5, 0.5, 0.5],
        [5, 0.5, 2.0, 2.0, 0.5, 0.5],
        [5, 3.0, 0.5, 3.0, 3.0, 3.0],
    ]
    alpha = np.radians(np.array(deg, dtype=float)).T[:, :, None]  # (T, E, N) = (6, 3, 1)
    s = formation_episodes_summary(alpha, 1.0, settle_by=5.0)
    assert s["follower_episodes"] == 3 and s["settled"] == 2
    assert s["settle_time_median_s"] == pytest.approx(3.5)  # settled at 2 s and 5 s
    assert s["band_exits"] == 2  # the second leaves once, the third leaves once
    assert formation_episodes_summary(alpha, 1.0, settle_by=4.0)["settled"] == 1


def test_the_damped_law_holds_training_episodes_with_fewer_band_exits():
    """The shipped pair on 32 held-out episodes of its training distribution (rule DAMP's judge,
    smaller): every follower-episode settles under both laws, the damped one leaves its band
    far less often (measured on an AMD EPYC host: 10 exits against 0; 128 episodes, 52 against 4)."""
    from hydra import initialize_config_dir

    from tests.conftest import CONF_DIR
    from usv_marl.metrics import formation_episodes_summary
    from usv_marl.provenance import REPO_ROOT
    from usv_marl.studies import formation_episodes

    pf, facn = (str(REPO_ROOT / "usv_marl/pretrained" / f) for f in ("pfacn.pt", "facn.pt"))
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        letter, damped = (
            formation_episodes_summary(
                *formation_episodes(
                    pf, facn, 32, 777, True, d, ("+experiment=guided", "sim.compile=false")
                )
            )
            for d in (False, True)
        )
    assert letter["settled"] == damped["settled"] == 64
    assert letter["band_exits"] > 0 and damped["band_exits"] * 3 <= letter["band_exits"]
