"""guidance.ensemble: r_d as the mean command of several PFACN checkpoints (a seed ensemble)."""

import pytest
import torch
from tensordict import TensorDict

from usv_marl.agents.checkpoint import CheckpointError, actor_payload, atomic_save
from usv_marl.agents.ddpg import EnsembleActor
from usv_marl.agents.guidance import PFACN_PATH, load_pf_ensemble


def _actor_file(tmp_path, name, seed, obs_dim=6, bound=0.5):
    from usv_marl.agents.ddpg import DDPGAgent
    from usv_marl.config import AgentConfig

    torch.manual_seed(seed)
    cfg = AgentConfig(hidden=[16, 16])
    scale = list(cfg.pf_obs_scale) + [cfg.pf_int_scale] * (obs_dim - 6)
    ag = DDPGAgent(cfg, obs_dim, [-bound], [bound], scale)
    return atomic_save(actor_payload(ag, "path_following", obs_dim, scale), tmp_path / name)


def test_ensemble_command_is_the_members_mean_and_stays_bounded(tmp_path):
    paths = [_actor_file(tmp_path, f"a{i}.pt", seed=i) for i in range(3)]
    ens, ck = load_pf_ensemble(paths)
    assert isinstance(ens, EnsembleActor) and ck["obs_dim"] == 6
    obs = torch.randn(64, 6) * torch.tensor([1.0, 0.3, 10.0, 1.0, 50.0, 1.0])
    got = ens(TensorDict({"observation": obs}, [64]))["action"]
    each = torch.stack([m(TensorDict({"observation": obs}, [64]))["action"] for m in ens.members])
    assert not torch.allclose(each[0], each[1])  # the members differ, so the mean is not one of them
    torch.testing.assert_close(got, each.mean(0))
    assert got.abs().max() <= 0.5


def _eval(*ov):
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR
    from usv_marl.evaluate import run

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("evaluate", overrides=["guidance=ddpg", "figures=false", "scenario.duration=30", *ov]), run


def test_ensemble_of_one_policy_twice_is_that_policy(tmp_path):
    """End to end through evaluate: [P, P] steers exactly as P does, [P, Q] does not."""
    P = _actor_file(tmp_path, "p.pt", 5)
    cfg, run = _eval(f"guidance.ensemble=[{P},{P}]")
    twice = run(cfg, tmp_path / "2")
    cfg, run = _eval(f"guidance.checkpoint={P}")
    once = run(cfg, tmp_path / "1")
    for k in ("cross_track_rmse_after_25s", "command_total_variation", "final_cross_track_m"):
        assert twice[k] == pytest.approx(once[k], rel=1e-6, abs=1e-9), k
    cfg, run = _eval(f"guidance.ensemble=[{P},{_actor_file(tmp_path, 'q.pt', 0)}]")
    mixed = run(cfg, tmp_path / "3")
    assert abs(mixed["final_cross_track_m"] - once["final_cross_track_m"]) > 1e-3


def test_ensemble_config_and_checkpoint_errors(tmp_path):
    from usv_marl.config import ConfigError

    a, b = _actor_file(tmp_path, "a.pt", 0), _actor_file(tmp_path, "b.pt", 1)
    for ov, msg in [((f"guidance.ensemble=[{a},{b}]", "guidance=los"), "needs guidance=ddpg"),
                    ((f"guidance.ensemble=[{a}]",), "two or more"),
                    ((f"guidance.ensemble=[{a},{b}]", f"guidance.checkpoint={a}"), "either guidance.checkpoint")]:  # fmt: skip
        cfg, run = _eval(*ov)
        with pytest.raises(ConfigError, match=f"guidance.ensemble.*{msg}"):
            run(cfg, tmp_path / "x")
    seven = _actor_file(tmp_path, "a7.pt", 2, obs_dim=7)
    with pytest.raises(CheckpointError, match="a7.pt has obs_dim = 7.*a.pt has 6"):
        load_pf_ensemble([a, seven])
    wide = _actor_file(tmp_path, "w.pt", 3, bound=0.8)
    with pytest.raises(CheckpointError, match="w.pt has low = "):
        load_pf_ensemble([a, wide])
    with pytest.raises(CheckpointError, match="none.pt"):
        load_pf_ensemble([a, tmp_path / "none.pt"])
    with pytest.raises(CheckpointError, match="pfacn.pt is of kind 'ensemble': ensemble members must be actor checkpoints"):
        load_pf_ensemble([a, PFACN_PATH])  # the shipped ensemble is not a member; list its members' files instead
