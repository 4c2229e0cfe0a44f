"""The guided recipe (+experiment=guided, guided_pf; algorithm=td3_guided and, for the formation
stage, ddpg_guided's values; docs/training.md): named config files for options measured together,
nothing else. Its stages are the stages of the letter's curricula with those options set on the
command line (same cache keys), so a result measured with the overrides is the recipe's, and the
other experiments are unchanged."""

from hydra import compose, initialize_config_dir

from tests.conftest import CONF_DIR
from usv_marl.config import register_configs
from usv_marl.episodes import with_stage
from usv_marl.train import stage_key

OPTIONS = [  # ddpg_guided's
    "algorithm.prior=clos",
    "algorithm.prior_pull=1.0",
    "algorithm.pf_features=course",
    "algorithm.critic_layer_norm=true",
    "algorithm.actor_rate_penalty=0.02",
    "algorithm.compile=true",
    "env.pf_integral=true",
    "curriculum.stages.0.reward.sigma_y=0.25",
    "curriculum.stages.1.reward.sigma_y=0.25",
    "env.heading_hold_speed=0.5",  # the formation stage's (its key; the PF stages ignore it)
    "eval_formation.heading_hold_speed=0.5",
]
# td3_guided's PF stages, as rule ODD trained them (results log, 2026-12-25)
PF_OPTIONS = [
    "algorithm=td3",
    "algorithm.hidden=[128,128]",
    "algorithm.prior_pull_course_lead=0.75",
    "algorithm.pf_mirror_odd=true",
    "+curriculum.stages.0.env={random_disturbance_scale: [0.25, 1.75]}",
    "+curriculum.stages.1.env={random_disturbance_scale: [0.25, 1.75]}",
    "+curriculum.stages.1.algorithm={transfer_actor_anchor: 1.0}",
]
# ... and the formation stage on ddpg_guided's algorithm, as rules R5F and R5FS trained it
FACN_OPTIONS = [
    "+curriculum.stages.2.algorithm={name: ddpg, policy_delay: 1, hidden: [400, 300],"
    " prior_pull_course_lead: null, pf_mirror_odd: false}"
]


def _keys(cfg):
    keys, parent = [], None
    for st in cfg.curriculum.stages:
        parent = stage_key(cfg, st, parent)
        keys.append(parent)
    return keys


def test_guided_is_the_letters_curriculum_with_the_options():
    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        guided = compose("train", overrides=["+experiment=guided"])
        guided_pf = compose("train", overrides=["+experiment=guided_pf"])
        by_hand = compose(
            "train", overrides=["+experiment=formation", *OPTIONS, *PF_OPTIONS, *FACN_OPTIONS]
        )
        letter = compose("train", overrides=["+experiment=formation"])
        ddpg_guided = compose("train", overrides=["algorithm=ddpg_guided"]).algorithm
    assert guided.algorithm.name == "td3" and guided.algorithm.policy_delay == 2
    assert guided.algorithm.pf_features == "course" and list(guided.algorithm.hidden) == [128, 128]
    assert _keys(guided) == _keys(by_hand)
    assert _keys(guided_pf) == _keys(by_hand)[:2]  # the PF stages are shared with guided
    # the formation stage trains with ddpg_guided as it is (the letter's DDPG and networks)
    facn = with_stage(guided, guided.curriculum.stages[2]).algorithm
    assert facn == ddpg_guided
    for st in guided.curriculum.stages[:2]:
        assert list(with_stage(guided, st).env.random_disturbance_scale) == [0.25, 1.75]
    assert with_stage(guided, guided.curriculum.stages[1]).algorithm.transfer_actor_anchor == 1.0
    # the formation stage's current is the letter's
    assert guided.env.random_disturbance_scale is None
    # the letter's curriculum and algorithm=ddpg keep none of it
    assert letter.algorithm.prior is None and not letter.env.pf_integral
    assert not set(_keys(letter)) & set(_keys(guided))
