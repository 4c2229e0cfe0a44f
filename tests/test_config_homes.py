"""One home for each default: a config file never repeats a value its schema already holds.

The typed schemas of usv_marl/config.py hold the defaults of what Python builds without Hydra
(the envs' vessel, sim, controller, guidance law, disturbance; the algorithm); their YAML
options say only what they change. Groups only Hydra composes (scenarios, budgets, the training
distribution, the CLIs' own keys) keep their values in YAML, and their schemas mark those
fields MISSING. Either way each value is written once.
"""

from pathlib import Path

import pytest
import yaml
from omegaconf import OmegaConf

from tests.conftest import CONF_DIR
from usv_marl import config as C

CONF = Path(CONF_DIR)
SCHEMAS = {
    "vessel": C.VesselConfig,
    "sim": C.SimConfig,
    "controller": C.ControllerConfig,
    "guidance": C.GuidanceConfig,
    "algorithm": C.AlgorithmConfig,
    "budget": C.BudgetConfig,
    "scenario/paper_pf": C.ScenarioConfig,
    "scenario/paper_formation": C.FormationScenarioConfig,
    "scenario/route": C.RouteScenarioConfig,
    "scenario/survey": C.SurveyScenarioConfig,
    "train": C.TrainConfig,
    "evaluate": C.EvaluateConfig,
}


def _schema(path: Path):
    rel = path.relative_to(CONF).with_suffix("").as_posix()
    return SCHEMAS.get(rel) or SCHEMAS.get(rel.split("/")[0])


def _repeats(values: dict, schema, prefix: str = "") -> list[str]:
    out = []
    for k, v in values.items():
        # an option names itself (``name: los`` in guidance/los.yaml) even where that is the default
        if k in ("defaults", "hydra", "name") or k not in schema:
            continue
        if OmegaConf.is_missing(schema, k):
            continue
        node = schema[k]
        if isinstance(v, dict) and OmegaConf.is_dict(node):
            out += _repeats(v, node, f"{prefix}{k}.")
        elif (OmegaConf.to_container(node) if OmegaConf.is_config(node) else node) == v:
            out.append(prefix + k)
    return out


FILES = sorted(p for p in CONF.rglob("*.yaml") if _schema(p) is not None)


def test_every_config_group_has_a_schema_here():
    groups = {p.relative_to(CONF).parts[0] for p in CONF.rglob("*.yaml")}
    assert {"vessel", "sim", "controller", "guidance", "algorithm", "budget", "scenario"} <= {
        p.relative_to(CONF).parts[0] for p in FILES
    }
    assert groups - {p.relative_to(CONF).parts[0] for p in FILES} <= {
        "experiment",
        "hydra",
    }


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.relative_to(CONF).as_posix())
def test_no_config_file_repeats_its_schema(path):
    values = yaml.safe_load(path.read_text()) or {}
    schema = OmegaConf.structured(_schema(path))
    repeated = _repeats(values, schema)
    assert not repeated, (
        f"{path.relative_to(CONF)} repeats its schema's defaults for {repeated}: "
        "drop them there, or make the schema's field MISSING (usv_marl/config.py)"
    )


def test_a_value_left_out_of_a_config_file_fails_with_one_line(compose_eval):
    from omegaconf import MISSING, OmegaConf

    from usv_marl.config import ConfigError
    from usv_marl.evaluate import validate

    cfg = compose_eval("scenario=paper_pf")
    OmegaConf.update(cfg, "scenario.speed", MISSING)
    with pytest.raises(ConfigError, match=r"^scenario.speed: is not set"):
        validate(cfg)
