"""A stage's own algorithm changes (``curriculum.stages[N].algorithm``): merged into
``algorithm`` for that stage only, in its agent and its cache key, and validated at start."""

import pytest
import torch
from test_train import stage_keys, train_cfg

from usv_marl.agents.actor_critic import ActorCriticAgent
from usv_marl.config import ConfigError, validate_train

FINE_TUNE = "+curriculum.stages.1.algorithm.actor_lr=1e-5"


def test_a_stages_changes_enter_its_key_as_the_algorithm_it_trains_with():
    plain = stage_keys("+experiment=pf_target")
    tuned = stage_keys("+experiment=pf_target", FINE_TUNE)
    everywhere = stage_keys("+experiment=pf_target", "algorithm.actor_lr=1e-5")
    assert tuned[0] == plain[0]  # the source stage is the cached one
    assert tuned[1] != plain[1]
    assert tuned[1] == everywhere[1]  # the same stage, trained with the same algorithm
    # no changes, or changes equal to the defaults: the keys of every stage cached before
    assert stage_keys("+experiment=pf_target", "+curriculum.stages.1.algorithm={}") == plain


def test_only_that_stages_agent_gets_them(tmp_path, monkeypatch):
    from tests.conftest import tiny_pf_target
    from usv_marl.train import run_curriculum

    seen = []
    real = ActorCriticAgent.__init__

    def init(self, cfg, *args, **kwargs):
        seen.append((float(cfg.actor_lr), float(cfg.critic_lr)))
        real(self, cfg, *args, **kwargs)

    monkeypatch.setattr(ActorCriticAgent, "__init__", init)
    cfg = train_cfg(*tiny_pf_target(tmp_path, 200), FINE_TUNE)
    previous = torch.get_num_threads()
    try:
        run_curriculum(cfg, tmp_path / "out")
    finally:
        torch.set_num_threads(previous)
    assert seen == [(1e-4, 1e-3), (1e-5, 1e-3)]
    # each stage.pt holds the config as its stage trained
    from omegaconf import OmegaConf

    from usv_marl.agents.checkpoint import safe_load

    for name, lr in (("pf_source", 1e-4), ("pf_target", 1e-5)):
        (ck,) = (tmp_path / "runs" / "stages").glob(f"{name}-*/stage.pt")
        assert OmegaConf.create(safe_load(ck)["config"]).algorithm.actor_lr == lr


@pytest.mark.parametrize(
    "override, message",
    [
        (
            "+curriculum.stages.1.algorithm.actor_lr=-1",
            "^curriculum.stages\\[1\\].algorithm.actor_lr: must be > 0",
        ),
        (
            "+curriculum.stages.1.algorithm.nope=1",
            "^curriculum.stages\\[1\\].algorithm.nope: is not a key of algorithm",
        ),
        (
            "+curriculum.stages.1.algorithm.hidden=[64,64]",
            "^curriculum.stages\\[1\\].algorithm.hidden: changes the networks that 'pf_source'",
        ),
        (
            "+curriculum.stages.1.algorithm.actor_lr=abc",
            "^curriculum.stages\\[1\\].algorithm.actor_lr: Value 'abc' of type 'str' could not",
        ),
        (
            "+curriculum.stages.1.algorithm.name=td3",
            "^curriculum.stages\\[1\\].algorithm.name: changes the networks",
        ),
    ],
)
def test_bad_changes_fail_at_start_naming_the_stages_key(override, message):
    with pytest.raises(ConfigError, match=message):
        validate_train(train_cfg("+experiment=pf_target", override))


def test_a_stage_trained_from_scratch_may_change_its_networks():
    validate_train(
        train_cfg("+experiment=pf_target", "+curriculum.stages.0.algorithm.hidden=[64,64]")
    )
