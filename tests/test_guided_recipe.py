"""The guided recipe (+experiment=guided, guided_pf; algorithm=ddpg_guided; docs/training.md):
named config files for options measured together, nothing else. Its stages are the stages of the
letter's curricula with those options set on the command line (same cache keys), so a result
measured with the overrides is the recipe's, and the other experiments are unchanged."""

from hydra import compose, initialize_config_dir

from tests.conftest import CONF_DIR
from usv_marl.config import register_configs
from usv_marl.train import stage_key

OPTIONS = [
    "algorithm.prior=clos",
    "algorithm.prior_pull=1.0",
    "algorithm.pf_features=course",
    "algorithm.critic_layer_norm=true",
    "algorithm.actor_rate_penalty=0.02",
    "algorithm.compile=true",
    "env.pf_integral=true",
    "curriculum.stages.0.reward.sigma_y=0.5",
    "curriculum.stages.1.reward.sigma_y=0.5",
    "env.heading_hold_speed=0.5",  # the formation stage's (its key; the PF stages ignore it)
    "eval_formation.heading_hold_speed=0.5",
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
        by_hand = compose("train", overrides=["+experiment=formation", *OPTIONS])
        letter = compose("train", overrides=["+experiment=formation"])
    assert guided.algorithm.name == "ddpg" and guided.algorithm.pf_features == "course"
    assert _keys(guided) == _keys(by_hand)
    assert _keys(guided_pf) == _keys(by_hand)[:2]  # the PF stages are shared with guided
    # the letter's curriculum and algorithm=ddpg keep none of it
    assert letter.algorithm.prior is None and not letter.env.pf_integral
    assert not set(_keys(letter)) & set(_keys(guided))
