"""The shipped PFACN (usv_marl/pretrained/pfacn.pt, made by `make pretrained`: seed 0, fixed
before training, of the guided PF recipe, `+experiment=guided_pf`) on the paper scenario and
inside its training distribution, against the issue's per-seed goals."""

import math

import pytest

from usv_marl.agents.actor_guidance import PFACN_PATH
from usv_marl.evaluate import run

S = math.sqrt(0.5)


@pytest.fixture(scope="module")
def evaluate(tmp_path_factory):
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR

    cache = {}

    def _e(*ov):
        if ov not in cache:
            with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
                cache[ov] = run(
                    compose("evaluate", overrides=[*ov, "figures=false"]),
                    tmp_path_factory.mktemp("e"),
                )
        return cache[ov]

    return _e


def test_policy_is_shipped_with_its_card():
    import json

    from usv_marl.agents.checkpoint import safe_load

    assert PFACN_PATH.is_file(), "run `make pretrained`"
    card = json.loads(PFACN_PATH.with_suffix(".json").read_text())
    ck = safe_load(PFACN_PATH)  # torch.load(weights_only=True)
    # one policy, not an ensemble: seed 0 of the guided recipe (TD3), named by the card
    assert ck["kind"] == "actor" and ck["algorithm"] == "td3"
    assert card["command"].startswith("python experiments/pretrained.py")
    assert card["select"] == "single" and card["seeds"] == [0] and card["selected_seed"] == 0
    assert (
        card["experiment"] == "guided_pf"
        and "cross_track_rmse_after_25s" in card["metrics_paper_pf"]
    )
    assert json.loads(ck["card"]) == card  # the card inside the checkpoint is the one beside it


def test_card_metrics_are_the_shipped_policys(evaluate):
    import json

    card = json.loads(PFACN_PATH.with_suffix(".json").read_text())
    m = evaluate("guidance=ddpg")
    for k in ("cross_track_rmse_after_25s", "command_total_variation"):
        assert m[k] == pytest.approx(card["metrics_paper_pf"][k], rel=1e-6), k


def test_shipped_ddpg_beats_los_and_plos_on_paper_pf(evaluate):
    d = evaluate("guidance=ddpg")["cross_track_rmse_after_25s"]
    assert d < evaluate("guidance=los")["cross_track_rmse_after_25s"]
    assert d < evaluate("guidance=plos")["cross_track_rmse_after_25s"]


@pytest.mark.parametrize(
    "overrides",
    [
        # path angle 45 deg, vessel 10 m to port of it, heading along it
        ("scenario.path.end=[70.71,70.71]", f"scenario.initial_pose=[{10 * S},{-10 * S},45]"),
        # path angle 135 deg
        ("scenario.path.end=[-70.71,70.71]", f"scenario.initial_pose=[{10 * S},{10 * S},135]"),
        ("scenario.initial_pose=[0,15,0]",),  # 15 m to starboard
        ("scenario.speed=0.7",),
        ("scenario.speed=1.3",),
    ],
    ids=["path45", "path135", "offset+15", "speed0.7", "speed1.3"],
)
def test_converges_inside_training_distribution(evaluate, overrides):
    m = evaluate("guidance=ddpg", *overrides)
    assert m["settling_time_s"] is not None and m["settling_time_s"] <= 40.0, m["settling_time_s"]


def test_over_episodes_of_the_training_distribution():
    """The issue's per-seed goals on the 64 episodes of `make reproduce-pf` (seed 2026), which
    docs/training.md reports: the shipped policy converges (|y_e| < 0.5 m held from 40 s) in at
    least 60 and in at least as many as course-based LOS, none ends more than 2 m off, and its
    median RMSE after 25 s is at most 0.2 m and below CLOS's; LOS converges in almost none."""
    from hydra import initialize_config_dir

    from tests.conftest import CONF_DIR
    from usv_marl.studies import distribution_run, training_episodes

    # the episodes and the batched run of make reproduce-pf (usv_marl/studies.py)
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        ep = training_episodes(64, 2026, path_length=150.0)
        out = {g: distribution_run([f"guidance={g}"], ep) for g in ("ddpg", "los", "clos")}
    ddpg, clos = out["ddpg"], out["clos"]
    counts = {g: (o["converged"], o["far"]) for g, o in out.items()}
    assert ddpg["converged"] >= 60 and ddpg["converged"] >= clos["converged"], counts
    assert ddpg["far"] == 0 and ddpg["converged"] >= out["los"]["converged"] + 40, counts
    assert ddpg["rmse_after_25s_median"] <= 0.2
    assert ddpg["rmse_after_25s_median"] < clos["rmse_after_25s_median"]
