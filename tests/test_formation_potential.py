"""env.formation_potential (not in the letter; docs/formation.md, "Training the FACN"): a
formation stage that trains with eq. (5) applied in its env, u_d = u_c + zeta_u(alpha_e) where
|alpha_e| < 1 deg, as `python -m usv_marl.evaluate` applies it (formation.potential)."""

import pytest
import torch

from tests.conftest import before_option
from tests.test_train import train_cfg
from usv_marl.envs.fleet import INFO_KEYS


def _alpha_e_deg(potential: bool, steps: int = 160):
    """Followers that start within 0.1 m of their slots and are told u_DRL = 2 m/s for 8 s: |alpha_e| (deg)
    over the last 2 s, per env and follower."""
    from usv_marl.episodes import make_train_env, with_stage

    cfg = train_cfg(
        "+experiment=formation",
        f"env.formation_potential={str(potential).lower()}",
        "env.random_start_along=[-0.1,0.1]",  # within 0.6 deg of the slot at 10 m
    )
    st = cfg.curriculum.stages[2]
    env = make_train_env(with_stage(cfg, st), st.task, st.reward, 0, pf_heading="los", num_envs=4)
    assert env.task.cfg.potential_field is potential
    task = env.task
    task.reset(seed=0)
    a = torch.full((task.E, task.A), 2.0)
    alpha = torch.stack([task.step(a).table[..., INFO_KEYS.index("alpha_e")] for _ in range(steps)])
    return alpha[-40:, :, 1:].abs()  # the table holds alpha_e in degrees


def test_with_eq5_the_followers_keep_their_slots_whatever_the_facn_says():
    """Followers told 2 m/s run away from their slots without eq. (5); with it
    they hold u_c + zeta_u while inside the 1 deg band and stay in it."""
    on, off = _alpha_e_deg(True), _alpha_e_deg(False)
    # measured: 0.0012 deg damped (the default), 0.006 with the letter's eq. (5) (u_c alone,
    # without zeta_u: 0.37)
    assert float(on.max()) < 0.05
    assert float(off.min()) > 10.0


def test_the_option_enters_only_the_formation_stage_key_and_only_when_on():
    from usv_marl.train import stage_key

    def keys(*ov):
        c = train_cfg("+experiment=formation", *ov)
        return [stage_key(c, st, "p") for st in c.curriculum.stages]

    off, on = keys(), keys("env.formation_potential=true")
    assert on[:2] == off[:2] and on[2] != off[2]
    # off, the key is the one stages trained before the option was added have
    before = before_option(train_cfg("+experiment=formation"), "env", "formation_potential")
    assert stage_key(before, before.curriculum.stages[2], "p") == off[2]


def test_the_letters_eq5_in_training_keeps_the_key_it_had_before_the_damped_one():
    """env.formation_potential_damping=false trains with the letter's eq. (5), as every stage
    with env.formation_potential=true did before the damped law existed: the same key."""
    from usv_marl.train import stage_key

    letter = train_cfg(
        "+experiment=formation",
        "env.formation_potential=true",
        "env.formation_potential_damping=false",
    )
    damped = train_cfg("+experiment=formation", "env.formation_potential=true")
    before = before_option(damped, "env", "formation_potential_damping")
    key = lambda c: stage_key(c, c.curriculum.stages[2], "p")
    assert key(letter) == key(before) != key(damped)
    # and with the potential off the damping key changes nothing
    off = train_cfg("+experiment=formation", "env.formation_potential_damping=false")
    assert key(off) == key(train_cfg("+experiment=formation"))


@pytest.mark.parametrize("bad", ["maybe", "[1]"])
def test_a_bad_value_names_the_key(bad):
    """Hydra's typed merge refuses it at composition, naming the key (the schema's bool)."""
    with pytest.raises(Exception) as e:
        train_cfg("+experiment=formation", f"env.formation_potential={bad}")
    cause = str(e.value.__cause__)
    assert "is not a valid bool" in cause and "full_key: env.formation_potential" in cause
