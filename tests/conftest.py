import pytest
import torch

torch.set_num_threads(2)

CONF_DIR = str(__import__("pathlib").Path(__file__).resolve().parents[1] / "conf")


@pytest.fixture
def compose_eval():
    """compose_eval(*overrides) -> the composed ``evaluate`` config."""
    from hydra import compose, initialize_config_dir

    from usv_marl.config import register_configs

    register_configs()

    def _c(*overrides):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            return compose("evaluate", overrides=list(overrides) + ["figures=false"])

    return _c
