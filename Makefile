# HMDO-geom: every target bootstraps what it needs (idempotent).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.hmdo-installed
DEMO_OUT ?= demo_out

.PHONY: setup sysdeps demo test bench lint detect clean

setup: sysdeps $(STAMP)

sysdeps:
	@tools/ensure_sysdeps.sh

$(STAMP): pyproject.toml Makefile
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]' --config-settings editable_mode=compat
	@touch $@

demo: setup
	PATH="$(CURDIR)/$(BIN):$$PATH" tools/demo.sh $(DEMO_OUT)

test: setup
	$(BIN)/python -m pytest tests

bench: setup
	@for b in benchmarks/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

lint: setup
	$(BIN)/ruff check hmdo_geom template_builder calibration tests benchmarks

# Optional: the mediapipe hand detector (its own deps would replace our OpenCV, hence --no-deps).
detect: setup
	$(BIN)/python -m pip install --quiet -e '.[detect]'
	$(BIN)/python -m pip install --quiet --no-deps mediapipe==0.10.14

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
