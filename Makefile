# `make test` and `make demo` work on a fresh clone: each creates .venv and installs what it needs.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
# A second venv with the newest releases of the training stack, without RLlib (its extra pins
# gymnasium 1.2.x): `make test` runs the suite in both.
LATEST := .venv-latest
LPY := $(LATEST)/bin/python
NEWEST := gymnasium pettingzoo supersuit stable-baselines3
export SDL_VIDEODRIVER ?= dummy
export MPLBACKEND ?= Agg

.PHONY: test test-latest demo lint bench clean

$(VENV)/.core: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install -e .
	touch $@

# torch first, pinned: an unpinned torch pulled in by stable-baselines3 would fetch a CUDA build.
$(VENV)/.all: $(VENV)/.core
	$(PY) -m pip install torch==2.13.0
	$(PY) -m pip install -e ".[rl,rllib,torchrl,test]"
	touch $@

# The [bench] peers live here only: mpe2 needs pygame-ce, which shares pygame's package directory.
$(LATEST)/.installed: pyproject.toml
	$(PYTHON) -m venv $(LATEST)
	$(LPY) -m pip install --upgrade pip
	$(LPY) -m pip install torch==2.13.0
	$(LPY) -m pip install --upgrade -e ".[rl,torchrl,test,bench]" $(NEWEST)
	touch $@

test: $(VENV)/.all
	$(PY) -m ruff check infogather_env baselines tests
	$(PY) -m infogather_env.warmup  # compile the kernels once, before the test workers start
	$(PY) -m pytest -n 2 -q
	$(MAKE) test-latest

# Core and RL tests on the newest releases; RLlib and Ray are not installed here.
test-latest: $(LATEST)/.installed
	$(LPY) -m pip list --format=freeze \
		| grep -iE "^(gymnasium|pettingzoo|supersuit|stable.baselines3|torchrl|mpe2|vmas|pygame|pygame.ce|torch)=="
	$(LPY) -m infogather_env.warmup
	$(LPY) -m pytest -n 2 -q \
		--ignore=tests/integration/test_rllib.py --ignore=tests/integration/test_ray_cluster.py

demo: $(VENV)/.core
	$(VENV)/bin/infogather run indoor --policy gradient --steps 100 --out demo_out

lint: $(VENV)/.all
	$(PY) -m ruff check infogather_env baselines tests

bench: $(VENV)/.core
	$(VENV)/bin/infogather bench

clean:
	rm -rf $(VENV) $(LATEST) demo_out .pytest_cache
