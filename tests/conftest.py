import os

import pytest
import torch

# One process runs on two threads. Under `make test` two worker processes share the two cores,
# one thread each (two threads each oversubscribe them: a test ran 3-20x slower). A test that
# needs a thread count sets it (the learning runs of tests/test_train.py run on one and on two).
torch.set_num_threads(1 if os.environ.get("PYTEST_XDIST_WORKER") else 2)


# The envs compile their step by default (usv_marl.envs.fleet.ENV_SIM_DEFAULTS), which takes
# seconds per env config; the suite builds hundreds, so it runs them eagerly. The tests that
# take the fixture `shipped_env_defaults` (tests/test_env_defaults.py) run the shipped default,
# compiled, and check it against the eager path.
from usv_marl.envs import fleet as _fleet  # noqa: E402

SHIPPED_ENV_SIM_DEFAULTS = dict(_fleet.ENV_SIM_DEFAULTS)
_fleet.ENV_SIM_DEFAULTS = {**SHIPPED_ENV_SIM_DEFAULTS, "compile": False}


@pytest.fixture
def shipped_env_defaults(monkeypatch):
    monkeypatch.setattr(_fleet, "ENV_SIM_DEFAULTS", dict(SHIPPED_ENV_SIM_DEFAULTS))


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


def tiny_pf_target(tmp_path, transfer_frames: int) -> list[str]:
    """Overrides for a pf_source -> pf_target curriculum small enough for a unit test (32-32
    networks, 4 envs, 400 source frames, no live-evaluation episodes), run in ``tmp_path``."""
    return [
        "+experiment=pf_target",
        "algorithm.hidden=[32,32]",
        "algorithm.batch_size=32",
        "budget.num_envs=4",
        "budget.pf_frames=400",
        f"budget.pf_transfer_frames={transfer_frames}",
        "budget.init_random_frames=100",
        "budget.updates_per_step=1",
        "budget.checkpoint_every_frames=400",
        "live_eval.points=1",
        "live_eval.episodes=0",
        "live_eval.gif=false",
        "scenario.duration=5",
        "progress=false",
        "threads=1",
        f"runs_dir={tmp_path}/runs",
    ]


def compose_tiny_pf_target(tmp_path, *overrides: str, transfer_frames: int = 100):
    """The train config of ``tiny_pf_target`` with ``overrides`` on top."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("train", overrides=[*tiny_pf_target(tmp_path, transfer_frames), *overrides])


# `make test` runs the suite on two processes (pytest-xdist, `-n 2 --dist loadgroup
# --no-loadscope-reorder`). A test that takes a module-scoped fixture joins that fixture's
# group, so the fixture is built once, on one worker (a test that asks for one by
# request.getfixturevalue marks its group itself). The groups of the two learning runs of
# tests/test_train.py, each a few minutes, go first, one to each worker.
FIRST = ("test_train.short_run", "test_train.short_run_one_thread")


def before_option(cfg, group: str, key: str):
    """``cfg`` as configs were before the option ``group.key`` existed: a plain copy (the schema
    has the key) without it, for checking that an option left off keeps every stage key."""
    from omegaconf import OmegaConf

    before = OmegaConf.create(OmegaConf.to_container(cfg))
    del before[group][key]
    return before


def formation_key_ignores(override: str) -> bool:
    """Whether a path-following network option leaves the formation stage's key of
    ``+experiment=formation`` alone (the FACN reads X_F; its stage follows its frozen PFACN's
    checkpoint, which enters as the parent key)."""
    from hydra import compose, initialize_config_dir

    from usv_marl.train import stage_key

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        off, on = (
            compose("train", overrides=["+experiment=formation", *ov]) for ov in ([], [override])
        )
    return stage_key(off, off.curriculum.stages[2], "p") == stage_key(
        on, on.curriculum.stages[2], "p"
    )


def pytest_collection_modifyitems(config, items):
    for item in items:
        defs = getattr(item, "_fixtureinfo", None)
        groups = sorted(
            f"{item.path.stem}.{name}"
            for name, fixturedefs in (defs.name2fixturedefs.items() if defs else ())
            if fixturedefs[-1].scope == "module"
        )
        if groups and not item.get_closest_marker("xdist_group"):
            item.add_marker(pytest.mark.xdist_group("+".join(groups)))
    first = {g: i for i, g in enumerate(FIRST)}

    def rank(item):
        mark = item.get_closest_marker("xdist_group")
        return first.get(mark.args[0] if mark else None, len(first))

    items.sort(key=rank)  # stable: the rest keep their order


@pytest.fixture
def evaluate_fails(compose_eval, tmp_path, capsys):
    """evaluate_fails(*overrides) -> (exit code, stderr) of ``python -m usv_marl.evaluate``'s
    run with those overrides, in this process: the composed config run under ``cli.guarded``,
    as the command's main runs it (tests/test_evaluate.py checks that path end to end)."""
    from usv_marl.cli import guarded
    from usv_marl.evaluate import run

    def _f(*overrides):
        cfg = compose_eval(*overrides)
        with pytest.raises(SystemExit) as e:
            guarded("usv_marl.evaluate", lambda: run(cfg, tmp_path), tmp_path)
        return e.value.code, capsys.readouterr().err

    return _f
