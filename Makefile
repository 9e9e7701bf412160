# `make test` and `make demo` work on a fresh clone: each creates .venv and installs what it needs.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
export SDL_VIDEODRIVER ?= dummy
export MPLBACKEND ?= Agg

.PHONY: test demo lint bench clean

$(VENV)/.core: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install -e .
	touch $@

# torch first, pinned: an unpinned torch pulled in by stable-baselines3 would fetch a CUDA build.
$(VENV)/.all: $(VENV)/.core
	$(PY) -m pip install torch==2.13.0
	$(PY) -m pip install -e ".[rl,rllib,torchrl,fast,test]"
	touch $@

test: $(VENV)/.all
	$(PY) -m ruff check infogather_env baselines tests
	$(PY) -m pytest -n 2 -q

demo: $(VENV)/.core
	$(VENV)/bin/infogather run indoor --policy gradient --steps 100 --out demo_out

lint: $(VENV)/.all
	$(PY) -m ruff check infogather_env baselines tests

bench: $(VENV)/.core
	$(VENV)/bin/infogather bench

clean:
	rm -rf $(VENV) demo_out .pytest_cache
