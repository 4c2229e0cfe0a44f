"""The worked examples of docs/extending.md run as written: every python block executes, and
the vessel and scenario YAML blocks compose with the project's configs and pass validation."""

import re
import shutil
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from tests.conftest import CONF_DIR
from usv_marl.evaluate import validate

DOC = Path(CONF_DIR).parent / "docs" / "extending.md"
BLOCKS = re.findall(r"```(python|yaml)\n(.*?)```", DOC.read_text(), re.S)


def test_the_page_has_its_examples():
    kinds = [k for k, _ in BLOCKS]
    assert kinds.count("python") >= 2 and kinds.count("yaml") >= 3


@pytest.mark.parametrize("code", [c for k, c in BLOCKS if k == "python"])
def test_python_example_runs(code, capsys):
    from usv_marl.guidance import GUIDANCE_LAWS

    before = dict(GUIDANCE_LAWS)
    try:
        exec(compile(code, str(DOC), "exec"), {"__name__": "docs_example"})
    finally:  # an example may register a law: leave the registry as it was
        GUIDANCE_LAWS.clear()
        GUIDANCE_LAWS.update(before)


def test_yaml_examples_compose_and_validate(tmp_path):
    conf = tmp_path / "conf"
    shutil.copytree(CONF_DIR, conf)
    written = {}
    for kind, text in BLOCKS:
        path = text.splitlines()[0].removeprefix("# ").strip()
        if kind == "yaml" and path.startswith(("conf/vessel/", "conf/scenario/")):
            (tmp_path / path).write_text(text)
            written[path.split("/")[1]] = Path(path).stem
    assert set(written) == {"vessel", "scenario"}
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = compose(
            "evaluate",
            overrides=[f"vessel={written['vessel']}", f"scenario={written['scenario']}"],
        )
        validate(cfg)
    assert cfg.vessel.model.m == pytest.approx(28.56) and cfg.vessel.tau_u_max == 20.0
    assert len(cfg.scenario.route.waypoints) == 4 and cfg.scenario.speed == 1.2
