# HMDO-geom: every target bootstraps what it needs (idempotent).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.hmdo-installed
EXTRAS := $(VENV)/.hmdo-extras
DETECT := $(VENV)/.hmdo-detect
DEMO_OUT ?= demo_out

.PHONY: setup sysdeps demo test bench lint detect extras clean

setup: sysdeps $(STAMP)

sysdeps:
	@tools/ensure_sysdeps.sh

$(STAMP): pyproject.toml Makefile
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]' --config-settings editable_mode=compat
	@touch $@

# The demo detects its hands with mediapipe (the detect extra); `hmdo demo --detector simulated` does not need it.
demo: setup $(DETECT)
	$(BIN)/hmdo demo --out $(DEMO_OUT)

# The tests exercise the optional extras too (mediapipe detector, torch training + ONNX export),
# so `make test` installs them; `make demo` needs mediapipe alone.
test: setup extras
	$(BIN)/python -m pytest tests

bench: setup extras
	@for b in benchmarks/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

lint: setup
	$(BIN)/ruff check hmdo_geom template_builder calibration tests benchmarks

# The mediapipe hand detector (its own deps would replace our OpenCV, hence --no-deps).
detect: setup $(DETECT)

$(DETECT): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[detect]' --config-settings editable_mode=compat
	$(BIN)/python -m pip install --quiet --no-deps mediapipe==0.10.14
	@touch $@

# detect + learn + scale extras, and the benchmark peers (aniposelib without its opencv-contrib dependency).
extras: $(EXTRAS)

$(EXTRAS): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[dev,detect,learn,scale,bench]' --config-settings editable_mode=compat
	$(BIN)/python -m pip install --quiet --no-deps mediapipe==0.10.14 aniposelib==0.8.0
	@touch $@ $(DETECT)

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
