# Every target creates .venv and installs the package on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean peers

# The install goes through uv (itself a pip package, installed into the venv first), which
# downloads and unpacks in parallel: 19 s instead of pip's 44 s for the same versions, on an
# empty download cache (2 cores, 2026-12-23). Where uv cannot be had, pip installs instead.
# Neither byte-compiles at install (pip did, one file at a time, about 45 of its 85 s here, most
# of it never imported); Python compiles what is imported the first time it is imported.
# PYTHONDONTWRITEBYTECODE (set on some machines) would make every process compile its imports
# again, so the targets below let Python write the bytecode.
export PYTHONDONTWRITEBYTECODE :=

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	($(PY) -m pip install -q 'uv>=0.4,<1' && $(VENV)/bin/uv pip install -q --python $(PY) -e '.[dev]') \
		|| $(PY) -m pip install -q --no-compile -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/openended demo

# One pytest process on two pytest-xdist workers (compiles are single-threaded: two workers use
# both cores), each with its own JAX cache folder. tests/conftest.py hands the workers the units
# of work (a test file, or one command of test_all_commands.py) heaviest first by their cost in
# tests/durations.json. TEST_PARTS splits the suite into processes run one after the other
# (`make test TEST_PARTS="1/2 2/2"`: the units dealt to the parts by cost): the suite ran as two
# parts from 2026-12-23, after XLA's CPU runtime had crashed (a segfault in libgcc_s while
# unwinding) late in a single-process run without workers on 2026-12-17, the day its persistent
# cache also crashed runs before each worker had its own folder. One process saves a second
# start-up and collection, and its workers keep compiled functions across more files: the
# install and the suite took 15 + 467 s instead of 18 + 518 s (fresh clone, cold cache,
# 2026-12-24; README).
# --durations lists the slowest tests, so a CI log shows where the time goes;
# OPENENDED_COMPILE_PROFILE=FILE records compile time per test (tests/compile_profile.py
# summarises it and rewrites tests/durations.json).
TEST_PARTS := 1/1

test: $(STAMP)
	@rc=0; for p in $(TEST_PARTS); do OPENENDED_TEST_PART=$$p $(PY) -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder --durations=10 tests || rc=1; done; exit $$rc

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks

# The peers' own code for the benchmarks that run it (docs/benchmarks.md), each in its own venv.
# minimax pins JAX 0.4.35 (it calls jax.tree_map, removed in 0.6). JaxUED's repository at its
# HEAD, 0f8f128 (its examples call jax.tree_util.tree_map), runs on our JAX: .venv-jaxued gets
# the versions .venv has of JAX and its libraries, then the checkout with --no-deps. GitHub may be
# out of reach where PyPI is not: clone https://github.com/DramaCow/jaxued elsewhere, check out
# 0f8f128 and pass its path, e.g. make peers JAXUED_REPO=../jaxued.
PEER_PINS := "jax==0.4.35" "jaxlib==0.4.35" "flax==0.10.2" "optax==0.2.4" "chex==0.1.87" "orbax-checkpoint==0.10.2"
JAXUED_REPO ?= ../jaxued
OUR_JAX = $$($(PY) -c 'import importlib.metadata as m; print(" ".join(f"{p}=={m.version(p)}" for p in ("jax", "jaxlib", "flax", "optax", "chex", "orbax-checkpoint", "gymnax")))')
peers: .venv-jaxued/.installed .venv-ued/.installed

.venv-jaxued/.installed: $(STAMP)
	@test -f $(JAXUED_REPO)/pyproject.toml || { echo "no JaxUED checkout at $(JAXUED_REPO): git clone https://github.com/DramaCow/jaxued, git checkout 0f8f128, make peers JAXUED_REPO=PATH"; exit 2; }
	$(PYTHON) -m venv .venv-jaxued
	.venv-jaxued/bin/pip install -q $(OUR_JAX) six distrax wandb
	.venv-jaxued/bin/pip install -q --no-deps -e $(JAXUED_REPO)
	touch $@

.venv-ued/.installed:
	$(PYTHON) -m venv .venv-ued
	.venv-ued/bin/pip install -q ued $(PEER_PINS)
	touch $@

clean:
	rm -rf $(VENV)
