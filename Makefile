# Every target creates .venv and installs the package on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/openended demo

# Three pytest processes, one after the other: XLA's CPU runtime has crashed (a segfault in
# libgcc_s while unwinding) late in single-process runs that had compiled several hundred
# programs; a fresh process per third of the suite stays far below that.
TEST_GROUPS := 'tests/test_[a-c]*.py' 'tests/test_[d-p]*.py' 'tests/test_[q-z]*.py'

test: $(STAMP)
	@rc=0; for g in $(TEST_GROUPS); do $(PY) -m pytest -q $$g || rc=1; done; exit $$rc

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks

clean:
	rm -rf $(VENV)
