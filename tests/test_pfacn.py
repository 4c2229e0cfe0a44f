"""The shipped PFACN (usv_marl/pretrained/pfacn.pt, made by `make pretrained`) on the
paper scenario and inside its training distribution."""

import math
from pathlib import Path

import pytest

from usv_marl.agents.guidance import PFACN_PATH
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
                cache[ov] = run(compose("evaluate", overrides=[*ov, "figures=false"]), tmp_path_factory.mktemp("e"))
        return cache[ov]

    return _e


def test_policy_is_shipped_with_its_card():
    assert PFACN_PATH.is_file(), "run `make pretrained`"
    card = PFACN_PATH.with_suffix(".json")
    assert card.is_file() and '"command"' in card.read_text()


def test_shipped_ddpg_beats_los_and_plos_on_paper_pf(evaluate):
    d = evaluate("guidance=ddpg")["cross_track_rmse_after_25s"]
    assert d < evaluate("guidance=los")["cross_track_rmse_after_25s"]
    assert d < evaluate("guidance=plos")["cross_track_rmse_after_25s"]


# The shipped seed-0 policy converges in three of the five (20.2, 33.3 and 17.6 s); over 3
# seeds 3, 3, 2, 2, 2 of 3 (experiments/results/reproduce/report.md; seed 2 in all five)
MISS = "measured miss of the shipped fast-budget policy (see docs/training.md): "


@pytest.mark.parametrize(
    "overrides",
    [
        # path angle 45 deg, vessel 10 m to port of it, heading along it
        ("scenario.path.end=[70.71,70.71]", f"scenario.initial_pose=[{10 * S},{-10 * S},45]"),
        # path angle 135 deg
        ("scenario.path.end=[-70.71,70.71]", f"scenario.initial_pose=[{10 * S},{10 * S},135]"),
        ("scenario.initial_pose=[0,15,0]",),  # 15 m to starboard
        pytest.param(("scenario.speed=0.7",), marks=pytest.mark.xfail(strict=True, reason=MISS + "|y_e| ends at 0.75 m")),
        pytest.param(("scenario.speed=1.3",), marks=pytest.mark.xfail(strict=True, reason=MISS + "|y_e| ends at 0.56 m")),
    ],
    ids=["path45", "path135", "offset+15", "speed0.7", "speed1.3"],
)  # fmt: skip
def test_converges_inside_training_distribution(evaluate, overrides):
    m = evaluate("guidance=ddpg", *overrides)
    assert m["settling_time_s"] is not None and m["settling_time_s"] <= 40.0, m["settling_time_s"]
