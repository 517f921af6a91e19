# The two commands of the README: `make run` (main job) and `make test` (the tests).
# Both create .venv from pyproject.toml on first use.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
# The CPU build of torch 2.13.0 lies on disk on the project's machines; elsewhere pip fetches
# the platform's normal build. Override with `make TORCH=torch` to take any release.
TORCH ?= torch==2.13.0

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q "$(TORCH)"
	$(VENV)/bin/pip install -q -e ".[dev,torchrl,minari,ray]"
	touch $@

.PHONY: install run test
install: $(VENV)/.installed

run: $(VENV)/.installed
	$(VENV)/bin/o3bench run

test: $(VENV)/.installed
	$(VENV)/bin/python -m pytest
