# usv_marl: every target that needs the environment builds .venv first if it is missing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
TORCH  ?= torch==2.13.0
# A GPU user: make install TORCH="torch==2.13.0 --index-url https://download.pytorch.org/whl/cu126"
# (or install torch first by hand, then `make install`; a torch already in .venv is kept).

.PHONY: install test bench evaluate compare clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q $(TORCH)
	$(PY) -m pip install -q -e ".[test,sweep]"
	touch $@

install: $(VENV)/.installed

test: install
	$(PY) -m pytest

bench: install
	$(PY) -m usv_marl.bench

evaluate: install
	$(PY) -m usv_marl.evaluate

compare: install
	$(PY) -m usv_marl.evaluate -m scenario=paper_pf guidance=los,plos,ilos,alos hydra.sweep.dir=outputs/compare
	$(PY) experiments/compare_baselines.py outputs/compare

clean:
	rm -rf outputs multirun runs .pytest_cache
