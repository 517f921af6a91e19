# The two commands of the README: `make run` (main job) and `make test` (the tests).
# Both create .venv from pyproject.toml on first use.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
# The CPU build of torch 2.13.0 lies on disk on the project's machines; elsewhere pip fetches
# the platform's normal build. Override with `make TORCH=torch` to take any release.
TORCH ?= torch==2.13.0
# The behaviour zoo's weights: one data package per task suite, built from tasks/zoo/packages/.
ZOO_PACKAGES = tasks/zoo/packages/bullet tasks/zoo/packages/velocity tasks/zoo/packages/circle

$(VENV)/.installed: pyproject.toml setup.py $(addsuffix /pyproject.toml,$(ZOO_PACKAGES))
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q "$(TORCH)"
	$(VENV)/bin/pip install -q -e ".[dev,torchrl,minari,ray]" $(addprefix ./,$(ZOO_PACKAGES))
	touch $@

.PHONY: install run test
install: $(VENV)/.installed

run: $(VENV)/.installed
	$(VENV)/bin/o3bench run

test: $(VENV)/.installed
	$(VENV)/bin/python -m pytest
