# Two commands set everything up on a fresh machine and are fast when it is already there:
#   make demo   runs the main job (writes runs/demo)
#   make test   runs the test suite
#   make viewer-screenshots   screenshots of rerun's web viewer (runs/viewer)
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO_OUT ?= runs/demo

.PHONY: demo test lint bench clean setup viewer-screenshots

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/ensure-system-deps.sh
	bash scripts/ensure-system-deps.sh
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	mkdir -p $(DEMO_OUT)
	$(BIN)/diktiometric explore --world fig3 --seed 1 --out $(DEMO_OUT) --rrd $(DEMO_OUT)/explore.rrd
	@echo "figure (world, diktiometric map, occupancy grid): $(DEMO_OUT)/fig3.png"
	@echo "coverage over distance: $(DEMO_OUT)/coverage.png"
	@echo "recording: $(DEMO_OUT)/explore.rrd (open it with $(BIN)/rerun $(DEMO_OUT)/explore.rrd)"

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

# screenshots of rerun's web viewer in headless Chromium (every view of the fig3 scene)
viewer-screenshots: $(STAMP)
	$(BIN)/python scripts/viewer-screenshots.py --out runs/viewer

bench: $(STAMP)
	$(BIN)/diktiometric bench all --out runs/bench

clean:
	rm -rf $(VENV) runs dist build .pytest_cache .ruff_cache
