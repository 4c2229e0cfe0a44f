"""The shipped PFACN (usv_marl/pretrained/pfacn.pt, made by `make pretrained`: the seed
ensemble of seeds 0, 1 and 2 of the default curriculum) on the paper scenario and inside its
training distribution."""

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
    assert ck["kind"] == "ensemble" and len(ck["members"]) == len(card["members"]) == 3
    assert card["command"].startswith("python experiments/pretrained.py") and json.loads(
        ck["card"]
    )["seeds"] == [0, 1, 2]
    # every member is a different policy, and the card's ensemble metrics are those of this file
    w = [next(v for k, v in m["actor"].items() if k.endswith("weight")) for m in ck["members"]]
    assert not any(w[i].equal(w[j]) for i in range(3) for j in range(i))
    assert {m["seed"] for m in card["members"]} == {
        0,
        1,
        2,
    } and "cross_track_rmse_after_25s" in card["metrics_paper_pf"]
    assert json.loads(ck["card"]) == card  # the card inside the checkpoint is the one beside it


def test_card_metrics_are_the_shipped_ensembles(evaluate):
    import json

    card = json.loads(PFACN_PATH.with_suffix(".json").read_text())
    m = evaluate("guidance=ddpg")
    for k in ("cross_track_rmse_after_25s", "command_total_variation"):
        assert m[k] == pytest.approx(card["metrics_paper_pf"][k], rel=1e-6), k


def test_shipped_ddpg_beats_los_and_plos_on_paper_pf(evaluate):
    d = evaluate("guidance=ddpg")["cross_track_rmse_after_25s"]
    assert d < evaluate("guidance=los")["cross_track_rmse_after_25s"]
    assert d < evaluate("guidance=plos")["cross_track_rmse_after_25s"]


# The shipped ensemble converges in four of the five (12.9, 20.4, 19.7, 17.5 s); its seed-0
# member alone in three; single seeds 3, 3, 2, 2, 2 of 3 (experiments/results/reproduce/report.md)
MISS = "measured miss of the shipped fast-budget ensemble (see experiments/results/LOG.md): "


@pytest.mark.parametrize(
    "overrides",
    [
        # path angle 45 deg, vessel 10 m to port of it, heading along it
        ("scenario.path.end=[70.71,70.71]", f"scenario.initial_pose=[{10 * S},{-10 * S},45]"),
        # path angle 135 deg
        ("scenario.path.end=[-70.71,70.71]", f"scenario.initial_pose=[{10 * S},{10 * S},135]"),
        ("scenario.initial_pose=[0,15,0]",),  # 15 m to starboard
        ("scenario.speed=0.7",),
        pytest.param(
            ("scenario.speed=1.3",),
            marks=pytest.mark.xfail(strict=True, reason=MISS + "|y_e| ends at 0.54 m"),
        ),
    ],
    ids=["path45", "path135", "offset+15", "speed0.7", "speed1.3"],
)
def test_converges_inside_training_distribution(evaluate, overrides):
    m = evaluate("guidance=ddpg", *overrides)
    assert m["settling_time_s"] is not None and m["settling_time_s"] <= 40.0, m["settling_time_s"]


def test_over_episodes_of_the_training_distribution():
    """What docs/training.md claims for the 64 episodes of `make reproduce-pf` (seed 2026): the
    shipped ensemble converges in more than half of them (LOS in almost none), and where the
    integral laws converge about as often, it holds the path closer (median RMSE after 25 s)."""
    from hydra import initialize_config_dir

    from tests.conftest import CONF_DIR
    from usv_marl.studies import distribution_run, training_episodes

    # the episodes and the batched run of make reproduce-pf (usv_marl/studies.py)
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        ep = training_episodes(64, 2026, path_length=150.0)
        out = {g: distribution_run([f"guidance={g}"], ep) for g in ("ddpg", "los", "ilos", "alos")}
    ddpg = out["ddpg"]
    assert ddpg["converged"] > 32 and ddpg["converged"] >= out["los"]["converged"] + 20, {
        g: o["converged"] for g, o in out.items()
    }
    for law in ("ilos", "alos"):
        assert abs(ddpg["converged"] - out[law]["converged"]) <= 8
        assert ddpg["rmse_after_25s_median"] < 0.8 * out[law]["rmse_after_25s_median"]
