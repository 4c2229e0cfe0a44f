"""guidance.ensemble: r_d as the mean (or median) command of several PFACN checkpoints (a seed ensemble)."""

import math

import pytest
import torch
from tensordict import TensorDict

from usv_marl.agents.actor_critic import EnsembleActor
from usv_marl.agents.actor_guidance import load_pf_ensemble
from usv_marl.agents.checkpoint import CheckpointError, actor_payload, atomic_save


def _actor_file(tmp_path, name, seed, obs_dim=6, bound=0.5):
    from usv_marl.agents.actor_critic import ActorCriticAgent
    from usv_marl.config import AlgorithmConfig

    torch.manual_seed(seed)
    cfg = AlgorithmConfig(hidden=[16, 16])
    scale = list(cfg.pf_obs_scale) + [cfg.pf_int_scale] * (obs_dim - 6)
    ag = ActorCriticAgent(cfg, obs_dim, [-bound], [bound], scale)
    return atomic_save(actor_payload(ag, "path_following", obs_dim, scale), tmp_path / name)


def test_ensemble_command_is_the_members_mean_and_stays_bounded(tmp_path):
    paths = [_actor_file(tmp_path, f"a{i}.pt", seed=i) for i in range(3)]
    ens, ck = load_pf_ensemble(paths)
    assert isinstance(ens, EnsembleActor) and ck["obs_dim"] == 6
    obs = torch.randn(64, 6) * torch.tensor([1.0, 0.3, 10.0, 1.0, 50.0, 1.0])
    got = ens(TensorDict({"observation": obs}, [64]))["action"]
    each = torch.stack([m(TensorDict({"observation": obs}, [64]))["action"] for m in ens.members])
    # the members differ, so the mean is not one of them
    assert not torch.allclose(each[0], each[1])
    torch.testing.assert_close(got, each.mean(0))


def _eval(*ov):
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR
    from usv_marl.evaluate import run

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(
            "evaluate", overrides=["guidance=ddpg", "figures=false", "scenario.duration=30", *ov]
        ), run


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
    for ov, msg in [
        ((f"guidance.ensemble=[{a},{b}]", "guidance=los"), "needs guidance=ddpg"),
        ((f"guidance.ensemble=[{a}]",), "two or more"),
        (
            (f"guidance.ensemble=[{a},{b}]", f"guidance.checkpoint={a}"),
            "either guidance.checkpoint",
        ),
    ]:
        cfg, run = _eval(*ov)
        with pytest.raises(ConfigError, match=f"guidance.ensemble.*{msg}"):
            run(cfg, tmp_path / "x")
    # a checkpoint under a classical law (it would steer with the law, the file unread)
    for sc in ("paper_pf", "paper_formation"):
        cfg, run = _eval(f"guidance.checkpoint={a}", "guidance=los", f"scenario={sc}")
        with pytest.raises(
            ConfigError, match="guidance.checkpoint: .*needs guidance=ddpg, not 'los'"
        ):
            run(cfg, tmp_path / "x")
    seven = _actor_file(tmp_path, "a7.pt", 2, obs_dim=7)
    with pytest.raises(CheckpointError, match="a7.pt has obs_dim = 7.*a.pt has 6"):
        load_pf_ensemble([a, seven])
    wide = _actor_file(tmp_path, "w.pt", 3, bound=0.8)
    with pytest.raises(CheckpointError, match="w.pt has low = "):
        load_pf_ensemble([a, wide])
    with pytest.raises(CheckpointError, match="none.pt"):
        load_pf_ensemble([a, tmp_path / "none.pt"])
    from usv_marl.agents.actor_guidance import pf_ensemble_payload

    ens = atomic_save(pf_ensemble_payload([a, b], {"card": "{}"}), tmp_path / "ens.pt")
    with pytest.raises(
        CheckpointError,
        match="ens.pt is of kind 'ensemble': ensemble members must be actor checkpoints",
    ):
        # an ensemble file is not a member; list its members' files instead
        load_pf_ensemble([a, ens])


def test_ensemble_checkpoint_file_loads_as_the_mean_everywhere(tmp_path):
    """A written ensemble checkpoint (`pretrained.py --select ensemble`'s kind) loads through load_actor,
    as guidance=ddpg, guidance.checkpoint and curriculum.pf_checkpoint load it, to the mean of
    its members, and steers the formation task's ActorHeading with that mean."""
    from usv_marl.agents.actor_guidance import (
        PF_OBS_DIMS,
        ActorHeading,
        load_pf_actor,
        pf_ensemble_payload,
    )
    from usv_marl.agents.checkpoint import load_actor, safe_load
    from usv_marl.geometry import PathErrors

    paths = [_actor_file(tmp_path, f"m{i}.pt", seed=10 + i) for i in range(2)]
    f = atomic_save(pf_ensemble_payload(paths, {"card": "{}"}), tmp_path / "ens.pt")
    assert safe_load(f)["kind"] == "ensemble"  # weights_only=True
    members = [load_actor(p, "path_following", 6)[0] for p in paths]
    ens, ck = load_actor(f, "path_following", PF_OBS_DIMS)
    assert isinstance(ens, EnsembleActor) and ck["obs_dim"] == 6 and len(ens.members) == 2
    obs = torch.randn(32, 6) * torch.tensor([1.0, 0.3, 10.0, 1.0, 50.0, 1.0])
    each = torch.stack([m(TensorDict({"observation": obs}, [32]))["action"] for m in members])
    assert not torch.allclose(each[0], each[1])
    torch.testing.assert_close(ens(TensorDict({"observation": obs}, [32]))["action"], each.mean(0))
    actor, ck = load_pf_actor(f)  # the frozen PFACN of a formation stage
    e = PathErrors(
        x_e=obs[:, 4],
        y_e=obs[:, 2],
        psi_e=obs[:, 0],
        x_e_dot=obs[:, 5],
        y_e_dot=obs[:, 3],
        psi_e_dot=obs[:, 1],
    )
    torch.testing.assert_close(ActorHeading(actor)(e), each.mean(0)[:, 0])


def test_pretrained_script_ships_an_ensemble_a_selection_or_one_seed(tmp_path):
    """experiments/pretrained.py end to end on a tiny budget of the letter's curriculum: two
    seeds trained (a multirun), their target policies as one ensemble file whose card is the one
    beside it, with each member's command and the ensemble's own paper_pf metrics; nothing else
    left beside it. Then the same stages, reused, shipped by validation and as a single seed;
    and the script's defaults, as make pretrained runs them (seed 0 of the guided recipe)."""
    import importlib.util
    import json

    from tests.conftest import CONF_DIR

    # the script itself, loaded from its file as `python experiments/pretrained.py` runs it
    path = __import__("pathlib").Path(CONF_DIR).parent / "experiments" / "pretrained.py"
    spec = importlib.util.spec_from_file_location("pretrained", path)
    pretrained = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(pretrained)

    from usv_marl.agents.actor_guidance import PF_OBS_DIMS
    from usv_marl.agents.checkpoint import load_actor, safe_load

    tiny = [
        "budget.pf_frames=480",
        "budget.pf_transfer_frames=240",
        "budget.num_envs=4",
        "budget.init_random_frames=120",
        "budget.updates_per_step=1",
        "live_eval.points=1",
        "live_eval.gif=false",
        "budget.checkpoint_every_frames=100000",
        "algorithm.hidden=[16,16]",
        "scenario.duration=30",
        "budget.validation_episodes=4",
        "env.max_steps=200",
    ]

    def ship(name: str, *args: str, overrides: tuple = ()):
        """experiments/pretrained.py into tmp_path/name/pfacn.pt, on the tiny budget."""
        out = tmp_path / name / "pfacn.pt"
        runs, sweep = str(tmp_path / "runs"), str(tmp_path / f"sweep-{name}")
        pretrained.main(
            [*args, "--jobs", "1", "--out", str(out), "--runs", runs, "--sweep", sweep, *tiny]
            + list(overrides)
        )
        return out

    letter = ("--experiment", "pf_target")  # the letter's curriculum (the default is guided_pf)
    out = ship("ship", *letter, "--select", "ensemble", "--seeds", "0", "1")
    assert sorted(p.name for p in out.parent.iterdir()) == ["pfacn.json", "pfacn.pt"]
    card, ck = json.loads(out.with_suffix(".json").read_text()), safe_load(out)
    assert ck["kind"] == "ensemble" and json.loads(ck["card"]) == card and card["seeds"] == [0, 1]
    assert [m["command"].split()[4] for m in card["members"]] == ["seed=0", "seed=1"] and not card[
        "stages_reused_from_cache"
    ]
    ens, _ = load_actor(out, "path_following", PF_OBS_DIMS)
    assert len(ens.members) == 2 and math.isfinite(
        card["metrics_paper_pf"]["cross_track_rmse_after_25s"]
    )
    # the card's metrics are the ensemble's on the members' scenario (30 s here), not a member's
    assert card["metrics_paper_pf_overrides"] == ["scenario.duration=30"]
    assert card["metrics_paper_pf"]["final_cross_track_m"] not in [
        m["metrics_paper_pf"]["final_cross_track_m"] for m in card["members"]
    ]
    # --select validation (the same stages, reused): the member with the lowest validation
    # cross-track RMS, as a plain actor file; every member's validation score on the card
    val = ship("ship2", *letter, "--seeds", "0", "1", "--reuse", "--select", "validation")
    vcard, vck = json.loads(val.with_suffix(".json").read_text()), safe_load(val)
    scores = {m["seed"]: m["validation"]["cross_track_rms_after_25s"] for m in vcard["members"]}
    assert scores == {
        m["seed"]: m["validation"]["cross_track_rms_after_25s"] for m in card["members"]
    }  # deterministic
    assert vck["kind"] == "actor" and vcard["selected_seed"] == min(scores, key=scores.get)
    assert len(vcard["stages_reused_from_cache"]) == 4  # pf_source and pf_target of both seeds
    chosen = safe_load(
        next(m["actor"] for m in vcard["members"] if m["seed"] == vcard["selected_seed"])
    )
    assert all(torch.equal(v, chosen["actor"][k]) for k, v in vck["actor"].items())
    # the rule is in the file and on the card (--reduce median writes it the same way: the payload
    # and loading of a median file are tested above, without a third training run here)
    assert safe_load(out)["reduce"] == card["reduce"] == "mean"
    # --select single: the one seed's target policy, the seed given (fixed before training)
    one = ship("ship3", *letter, "--seeds", "1", "--reuse")  # --select single is the default
    ocard, ock = json.loads(one.with_suffix(".json").read_text()), safe_load(one)
    assert ock["kind"] == "actor" and ocard["selected_seed"] == 1 and ocard["select"] == "single"
    seed1 = safe_load(next(m["actor"] for m in card["members"] if m["seed"] == 1))
    assert all(torch.equal(v, seed1["actor"][k]) for k, v in ock["actor"].items())
    # --select converged: most validation episodes converged, then the lower median RMSE
    conv = ship("ship4", *letter, "--select", "converged", "--seeds", "0", "1", "--reuse")
    ccard, cck = json.loads(conv.with_suffix(".json").read_text()), safe_load(conv)
    cs = {m["seed"]: tuple(m["validation_converged"]["score"]) for m in ccard["members"]}
    keys = {"converged", "rmse_after_25s_median", "command_total_variation_median", "score"}
    assert all(set(m["validation_converged"]) == keys for m in ccard["members"])
    assert cck["kind"] == "actor" and ccard["selected_seed"] == max(cs, key=cs.get)
    # the defaults, as make pretrained runs them: seed 0 of the guided recipe (guided_pf, its
    # jump-start from CLOS shortened and the update eager here), shipped as one plain actor of
    # seven inputs (X_PF and y_int) with the course features
    fast_prior = (
        "algorithm.prior_frames=120",
        "algorithm.prior_fit_updates=4",
        "algorithm.prior_critic_updates=4",
        "algorithm.compile=false",
    )
    guided = ship("ship5", overrides=fast_prior)
    gcard, gck = json.loads(guided.with_suffix(".json").read_text()), safe_load(guided)
    assert gck["kind"] == "actor" and gck["obs_dim"] == 7 and gck["features"] == "course"
    assert gcard["experiment"] == "guided_pf" and gcard["select"] == "single"
    assert gcard["seeds"] == [0] and gcard["selected_seed"] == 0
    for bad in (
        ["--seeds", "0", "1", "--select", "validation", "--reduce", "median"],
        ["--seeds", "0", "1"],  # single (the default) ships one seed
        ["--seeds", "0", "--select", "ensemble"],  # an ensemble needs two
    ):
        with pytest.raises(SystemExit):
            pretrained.main(bad)


def test_median_ensemble_ignores_one_outlying_member(tmp_path):
    """guidance.ensemble_reduce=median: the per-step median of the members' r_d. Of [P, P, Q] it is
    P's command whatever Q commands (the mean is pulled towards Q); of three different members it
    is, step by step, the middle one; of two it is their mean."""
    from usv_marl.agents.actor_guidance import load_pf_guidance
    from usv_marl.agents.checkpoint import load_actor

    P, Q, R = (_actor_file(tmp_path, f"{n}.pt", s) for n, s in (("p", 0), ("q", 1), ("r", 2)))
    torch.manual_seed(0)
    obs = torch.randn(64, 6) * torch.tensor([1.0, 0.3, 10.0, 1.0, 50.0, 1.0])
    act = lambda a: a(TensorDict({"observation": obs.clone()}, [64]))["action"]
    p = act(load_actor(P, "path_following", 6)[0])
    med = load_pf_guidance(ensemble=[P, Q, P], reduce="median")
    torch.testing.assert_close(act(med.actor), p, rtol=0, atol=0)
    assert not torch.allclose(act(load_pf_guidance(ensemble=[P, Q, P]).actor), p)  # the mean
    each = torch.stack([act(load_actor(f, "path_following", 6)[0]) for f in (P, Q, R)])
    assert each.argsort(0)[1].unique().numel() == 3  # each member is the middle one at some steps
    for order in (
        [P, Q, R],
        [R, P, Q],
        [Q, R, P],
    ):  # whichever member is the middle one, in any order
        torch.testing.assert_close(
            act(load_pf_guidance(ensemble=order, reduce="median").actor), each.sort(0).values[1]
        )
    torch.testing.assert_close(
        act(load_pf_guidance(ensemble=[P, Q], reduce="median").actor), each[:2].mean(0)
    )
    with pytest.raises(ValueError, match="reduce must be one of"):
        EnsembleActor([], reduce="max")


def test_ensemble_file_keeps_its_rule_and_the_config_replaces_it(tmp_path):
    """An ensemble checkpoint written with reduce=median loads as the median everywhere it loads
    (guidance.checkpoint, curriculum.pf_checkpoint); guidance.ensemble_reduce=mean replaces it; a
    file without the key (as the ensemble shipped until 2026-12-24 was written) is the mean."""
    from usv_marl.agents.actor_guidance import (
        PF_OBS_DIMS,
        load_pf_actor,
        load_pf_guidance,
        pf_ensemble_payload,
    )
    from usv_marl.agents.checkpoint import load_actor, safe_load

    paths = [_actor_file(tmp_path, f"m{i}.pt", seed=20 + i) for i in range(3)]
    f = atomic_save(pf_ensemble_payload(paths, reduce="median"), tmp_path / "med.pt")
    assert safe_load(f)["reduce"] == "median"
    assert load_actor(f, "path_following", PF_OBS_DIMS)[0].reduce == "median"
    # guidance.checkpoint
    assert load_pf_actor(f)[0].reduce == "median" and load_pf_guidance(f).actor.reduce == "median"
    assert load_pf_guidance(f, reduce="mean").actor.reduce == "mean"
    mean_file = atomic_save(pf_ensemble_payload(paths), tmp_path / "mean.pt")
    assert (
        load_pf_guidance(mean_file).actor.reduce == "mean"
        and load_pf_guidance(mean_file, reduce="median").actor.reduce == "median"
    )
    old = {k: v for k, v in safe_load(f).items() if k != "reduce"}
    assert (
        load_actor(atomic_save(old, tmp_path / "old.pt"), "path_following", PF_OBS_DIMS)[0].reduce
        == "mean"
    )
    with pytest.raises(CheckpointError, match="bad.pt combines its members by 'max'"):
        load_actor(
            atomic_save({**old, "reduce": "max"}, tmp_path / "bad.pt"),
            "path_following",
            PF_OBS_DIMS,
        )
    with pytest.raises(ValueError, match="reduce must be one of"):
        pf_ensemble_payload(paths, reduce="max")  # never written
    with pytest.raises(ValueError, match="reduce must be one of"):
        load_pf_guidance(f, reduce="max")  # an argument, not the file, is at fault


def test_ensemble_reduce_errors_name_the_key(tmp_path):
    from usv_marl.config import ConfigError

    a, b = _actor_file(tmp_path, "a.pt", 0), _actor_file(tmp_path, "b.pt", 1)
    for ov, msg in [
        (
            (f"guidance.ensemble=[{a},{b}]", "guidance.ensemble_reduce=max"),
            "must be one of mean, median",
        ),
        (("guidance=los", "guidance.ensemble_reduce=median"), "needs guidance=ddpg"),
    ]:
        cfg, run = _eval(*ov)
        with pytest.raises(ConfigError, match=f"guidance.ensemble_reduce: .*{msg}"):
            run(cfg, tmp_path / "x")
    cfg, run = _eval(f"guidance.checkpoint={a}", "guidance.ensemble_reduce=median")
    with pytest.raises(
        CheckpointError, match="a.pt is a single actor, not an ensemble: guidance.ensemble_reduce"
    ):
        run(cfg, tmp_path / "x")
