# The two commands of the README: `make run` (main job) and `make test` (the tests).
# Both create .venv from pyproject.toml on first use.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
# The CPU build of torch 2.13.0 lies on disk on the project's machines; elsewhere pip fetches
# the platform's normal build. Override with `make TORCH=torch` to take any release.
TORCH ?= torch==2.13.0
# The behaviour zoo's weights: one data package per task suite, built from tasks/zoo/packages/.
ZOO_PACKAGES = tasks/zoo/packages/bullet tasks/zoo/packages/velocity tasks/zoo/packages/circle

# `make run` needs o3bench and the zoo only; `make test` adds the extras the tests exercise (pytest,
# the docs site, TorchRL, Minari, Ray) on top of the same venv. --no-compile: Python compiles each
# module to bytecode when it is first imported, so pip need not compile every installed file
# (about 100 s of install against 56 s on the project's machine, docs/performance.md).
$(VENV)/.installed: pyproject.toml setup.py $(addsuffix /pyproject.toml,$(ZOO_PACKAGES))
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q --no-compile "$(TORCH)"
	$(VENV)/bin/pip install -q --no-compile -e . $(addprefix ./,$(ZOO_PACKAGES))
	touch $@

$(VENV)/.installed-dev: $(VENV)/.installed
	$(VENV)/bin/pip install -q --no-compile -e ".[dev,torchrl,minari,ray]"
	touch $@

.PHONY: install install-dev run test
install: $(VENV)/.installed
install-dev: $(VENV)/.installed-dev

run: $(VENV)/.installed
	$(VENV)/bin/o3bench run

# One pytest worker per core (pytest-xdist), at most 8: every test is independent and one-threaded.
test: $(VENV)/.installed-dev
	$(VENV)/bin/python -m pytest -n auto --maxprocesses 8
