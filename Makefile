# leafkit: `make reproduce` regenerates every report, `make test` runs the whole test suite.
# Both set up .venv from environment.lock first (once; again only when the lock changes).

# (plain python3 when neither is on PATH yet: scripts/setup_system.sh may apt-get it first)
PYTHON ?= $(shell command -v python3.11 || command -v python3 || echo python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.leafkit-setup
MODE   ?= quick
PYTEST_ARGS ?=

.PHONY: setup reproduce test lock bench lint clean help

# A mistyped MODE fails now, not after the 2-minute setup.
ifneq ($(filter reproduce,$(MAKECMDGOALS)),)
ifneq ($(filter-out smoke quick thesis,$(MODE))$(filter-out 1,$(words $(MODE))),)
$(error MODE=$(MODE) is not one of smoke, quick, thesis (make reproduce MODE=thesis))
endif
endif

help:
	@echo "make reproduce   run every notebook ($(MODE) mode) into reports/ (index: reports/index.html)"
	@echo "make test        run the whole test suite"
	@echo "make setup       create .venv from environment.lock (done by the two above)"
	@echo "make lock        re-resolve dependencies from pyproject.toml into environment.lock"
	@echo "make bench       run benchmarks/ and print their JSON"
	@echo "make lint        ruff"

setup: $(STAMP)

$(STAMP): environment.lock pyproject.toml scripts/setup_system.sh
	@sh scripts/setup_system.sh
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "leafkit needs Python >= 3.11, found " + sys.version.split()[0])'
# a .venv whose python or pip does not work (an interrupted setup, a removed interpreter) is made again
	@$(PY) -c 'import sys, pip; sys.exit(sys.version_info < (3, 11))' >/dev/null 2>&1 || { \
	  if [ -e $(VENV) ]; then echo "leafkit: .venv is incomplete or broken (an interrupted setup?): creating it again"; fi; \
	  rm -rf $(VENV) && $(PYTHON) -m venv $(VENV); }
	$(PY) -m pip install --quiet --disable-pip-version-check --upgrade pip
	$(PY) -m pip install --quiet --disable-pip-version-check -r environment.lock
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $(STAMP)

reproduce: setup
	$(VENV)/bin/leafkit reproduce --mode $(MODE)

test: setup
	$(PY) -m pytest -n 2 --dist loadfile -q $(PYTEST_ARGS)

lock:
	sh scripts/lock.sh

bench: setup
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b --json || exit 1; done

lint: setup
	$(VENV)/bin/ruff check leafkit tests benchmarks

clean:
	rm -rf reports/*.html reports/*.ipynb reports/status.json cad/out .pytest_cache
