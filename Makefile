# usv_marl: every target that needs the environment builds .venv first if it is missing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
TORCH  ?= torch==2.13.0
# A GPU user: make install TORCH="torch==2.13.0 --index-url https://download.pytorch.org/whl/cu126"
# (or install torch first by hand, then `make install`; a torch already in .venv is kept).

.PHONY: install test bench evaluate compare train pretrained pretrained-formation reproduce-pf reproduce-formation tensorboard clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q $(TORCH)
	$(PY) -m pip install -q -e ".[test,sweep]"
	touch $@

install: $(VENV)/.installed

test: install
	$(PY) -m pytest -q

bench: install
	$(PY) -m usv_marl.bench

evaluate: install
	$(PY) -m usv_marl.evaluate

compare: install
	$(PY) -m usv_marl.evaluate -m scenario=paper_pf guidance=los,plos,ilos,alos hydra.sweep.dir=outputs/compare
	$(PY) experiments/compare_baselines.py outputs/compare

train: install
	$(PY) -m usv_marl.train +experiment=pf_target

# The shipped PFACN: the default pf_source -> pf_target curriculum, seed 0, exported with its card.
pretrained: install
	$(PY) -m usv_marl.train +experiment=pf_target seed=0 cache=false threads=2 export=usv_marl/pretrained/pfacn.pt

# The shipped FACN, trained with the shipped PFACN steering every vehicle.
pretrained-formation: install
	$(PY) -m usv_marl.train +experiment=formation_only seed=0 cache=false threads=2 export=usv_marl/pretrained/facn.pt

# The letter's Table 1 and Fig. 3 (DDPG, LOS, PLOS, ILOS, ALOS on paper_pf).
reproduce-pf: install
	$(PY) experiments/reproduce_pf.py --out experiments/results/pf

# The letter's Figs. 4 and 5, and plug-and-play fleets of 4 and 6 followers.
reproduce-formation: install
	$(PY) experiments/reproduce_formation.py --out experiments/results/formation

tensorboard: install
	$(PY) -m tensorboard.main --logdir runs

clean:
	rm -rf outputs multirun runs .pytest_cache
