# The two commands a newcomer needs: `make demo` and `make test` (README.md).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: install test demo bench report clean

$(PY):
	$(PYTHON) -m venv $(VENV)

# Reinstall whenever pyproject.toml changes.
$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# MAVSDK and the rerun binary write under HOME: tests point HOME at a temp dir themselves.
test: $(STAMP)
	$(PY) -m pytest

demo: $(STAMP)
	$(VENV)/bin/famdq run sitl/scenarios/circle.toml --out out/demo

bench: $(STAMP)
	$(VENV)/bin/famdq bench

clean:
	rm -rf $(VENV) out build *.egg-info
