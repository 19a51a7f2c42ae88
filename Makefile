# The two commands a newcomer needs: `make demo` and `make test` (README.md).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: install bytecode test demo bench report clean

$(PY):
	$(PYTHON) -m venv $(VENV)

# Reinstall whenever pyproject.toml or the pinned versions (constraints.txt) change.
$(STAMP): pyproject.toml constraints.txt | $(PY)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# Bytecode for the project's own sources: with PYTHONDONTWRITEBYTECODE set (as on this machine) every
# process would otherwise recompile the 25,000-line MAVLink dialect at start (≈ 0.3 s each, measured).
bytecode: $(STAMP)
	$(PY) -m compileall -q famdq_link sitl tools

# MAVSDK and the rerun binary write under HOME: tests point HOME at a temp dir themselves.
test: bytecode
	$(PY) -m pytest

demo: bytecode
	$(VENV)/bin/famdq run sitl/scenarios/circle.toml --out out/demo

bench: bytecode
	$(VENV)/bin/famdq bench

clean:
	rm -rf $(VENV) out build *.egg-info
