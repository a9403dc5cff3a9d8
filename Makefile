# Entry points. Every target installs what it needs on first use (./setup.sh).
PRESET ?= paper
OUT ?= data/$(PRESET)
DATASET ?= data/paper
MODEL ?= paper
SET ?=
VENV ?= .venv
V2V = $(VENV)/bin/v2v
SETS = $(foreach s,$(SET),--set $(s))

.PHONY: setup render-dataset evaluate diagnose verify montecarlo lint test test-fast bench clean

setup:
	@./setup.sh $(VENV)

render-dataset: setup
	$(V2V) render-dataset --preset $(PRESET) --out $(OUT) $(SETS)

evaluate: setup
	@if [ ! -f $(DATASET)/dataset.json ] && [ "$(DATASET)" = "data/paper" ]; then \
		$(V2V) render-dataset --preset paper --out data/paper; fi
	$(V2V) evaluate --dataset $(DATASET)

diagnose: setup
	$(V2V) diagnose --dataset $(DATASET) --model $(MODEL)

verify: setup
	$(V2V) verify --dataset $(DATASET)

# The estimators' bounds checked by Monte Carlo (docs/estimation-results.md): each preset rendered
# noise-free (bound-check: 40-60 m at 4096 spp, -near: 20 m at 65536, 1200 x 800;
# bound-check-fullres: 40-60 m at 3600 x 2400, 16384 spp; minutes in all), then DRAWS
# sensor-noise draws per track.
DRAWS ?= 30
MC_PRESETS ?= bound-check bound-check-near bound-check-fullres
montecarlo: setup
	@for p in $(MC_PRESETS); do \
		$(V2V) render-dataset --preset $$p --out data/$$p && \
		$(V2V) montecarlo --dataset data/$$p --draws $(DRAWS) || exit 1; done

# Whole test files go to TEST_WORKERS processes (pytest-xdist), longest first (tests/conftest.py).
TEST_WORKERS ?= auto
XDIST = -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

# ruff's lint and format check (pyproject.toml); the import contracts are a test (tests/test_layers.py).
lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

test: lint
	$(VENV)/bin/python -m pytest -q $(XDIST) tests

# Unit tests and a few tiny renders (no dataset renders, no end-to-end diagnose): < 2 min.
test-fast: lint
	$(VENV)/bin/python -m pytest -q $(XDIST) -m "not slow" tests

bench: setup
	$(V2V) bench

clean:
	rm -rf data results bench/out
