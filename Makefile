# usv_marl: every target that needs the environment builds .venv first if it is missing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
TORCH  ?= torch==2.13.0
# A GPU user: make install TORCH="torch==2.13.0 --index-url https://download.pytorch.org/whl/cu126"
# (or install torch first by hand, then `make install`; a torch already in .venv is kept).

.PHONY: install install-ray lint format test bench evaluate compare train pretrained pretrained-formation reproduce reproduce-pf reproduce-formation reproduce-routes sweep-timing tensorboard clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q $(TORCH)
	$(PY) -m pip install -q -e ".[test,sweep]"
	touch $@

install: $(VENV)/.installed

# hydra/launcher=ray (about 400 MB more)
install-ray: install
	$(PY) -m pip install -q -e ".[test,sweep,ray]"

# ruff (pinned in .[test]; its rules are in pyproject.toml): `make format` rewrites, `make lint` checks.
lint: install
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

format: install
	$(PY) -m ruff check --fix .
	$(PY) -m ruff format .

# Two worker processes (pytest-xdist; tests/conftest.py groups the tests that share a module
# fixture and starts the two learning runs first). TEST_WORKERS=0 runs it in this process.
# OMP_WAIT_POLICY=PASSIVE: an idle OpenMP thread sleeps instead of spinning on a core the
# other worker needs (it changes speed only, never a result).
TEST_WORKERS ?= 2
test: lint
	OMP_WAIT_POLICY=PASSIVE $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup --no-loadscope-reorder

# The anchors (MPE2, VMAS) come with the .[bench] extra.
bench: install
	$(PY) -m pip install -q -e ".[test,sweep,bench]"
	$(PY) -m usv_marl.bench

evaluate: install
	$(PY) -m usv_marl.evaluate

compare: install
	$(PY) -m usv_marl.evaluate -m scenario=paper_pf guidance=los,plos,ilos,alos,clos hydra.sweep.dir=outputs/compare
	$(PY) experiments/compare_baselines.py outputs/compare

# The main job: the whole curriculum of the letter (pf_source -> pf_target -> formation).
train: install
	$(PY) -m usv_marl.train +experiment=formation

# The shipped PFACN: one seed (0, fixed before training) of the guided PF recipe
# (+experiment=guided_pf: docs/training.md), trained from scratch on one thread and exported as
# a plain actor with its card (experiments/pretrained.py's defaults; --reuse keeps cached
# stages). One thread, as the shipped policy was trained: the thread count can change the order
# of float sums, so another count may train a slightly different policy. Neither the letter's
# curriculum (make train) nor a seed ensemble (--select ensemble) is what ships.
pretrained: install
	$(PY) experiments/pretrained.py --out usv_marl/pretrained/pfacn.pt

# The shipped FACN: the formation stage of the same seed-0 guided curriculum (+experiment=guided),
# trained with the shipped PFACN steering every vehicle; its PF stages are those of make
# pretrained, reused from the stage cache when present. Exported with its card.
pretrained-formation: install
	$(PY) -m usv_marl.train +experiment=guided seed=0 threads=1 export=usv_marl/pretrained/facn.pt

# The letter's Table 1 and Fig. 3 (DDPG, LOS, PLOS, ILOS, ALOS on paper_pf).
reproduce-pf: install
	$(PY) experiments/reproduce_pf.py --out experiments/results/pf

# The letter's Figs. 4 and 5, and plug-and-play fleets of 4 and 6 followers.
reproduce-formation: install
	$(PY) experiments/reproduce_formation.py --out experiments/results/formation

# Every guidance law on the default route and 32 random routes, and the survey in formation
# (2 and 4 followers), with the shipped policies (docs/model.md "Waypoint routes").
reproduce-routes: install
	$(PY) experiments/reproduce_routes.py --out experiments/results/routes
	$(PY) experiments/survey_bound.py --out experiments/results/routes

# Everything end to end over 3 seeds: the curriculum per seed (one after the other; --jobs N runs N
# at once on joblib; stages cached under runs/),
# Table 1, generalisation, robustness, Figs. 3-5, and the algorithms table (ddpg, td3 and the guided
# recipe: each one's PF curriculum per seed), into experiments/results/reproduce/report.md.
reproduce: install
	$(PY) experiments/reproduce.py --seeds 0 1 2 --out experiments/results/reproduce

# A 2-job sweep on joblib against the same 2 jobs one after the other (docs/sweeps.md)
sweep-timing: install
	$(PY) experiments/sweep_timing.py

tensorboard: install
	$(PY) -m tensorboard.main --logdir runs/tb

clean:
	rm -rf outputs multirun runs .pytest_cache
