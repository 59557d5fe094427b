# redins — quick start: `make run`, `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
UV := $(BIN)/python -m uv

.PHONY: run test test-fast docs bench bench-foreign golden install clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	@# uv installs the same packages as pip, downloading and unpacking in parallel (README:
	@# how long an install takes); pip does it alone where uv cannot be had or fails
	( $(BIN)/python -m pip install -q 'uv>=0.5' && $(UV) pip install -q --python $(BIN)/python -e '.[all]' ) \
	  || ( $(BIN)/python -m pip install -q --upgrade pip && $(BIN)/python -m pip install -q -e '.[all]' )
	@# the editable install leaves src/ without bytecode: compile it now, so that start-up does not
	@# depend on the first run being allowed to write .pyc (PYTHONDONTWRITEBYTECODE)
	$(BIN)/python -m compileall -q src
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/redins compare --target-ci 0.10 --runs 16 --max-runs 120 --out out/report --overwrite --summary out/report/summary.md

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q tests

# the suite without the long statistical tests (@pytest.mark.slow), for the edit-test loop
test-fast: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q -m "not slow" tests

# the docs and the API reference (docstrings, via mkdocstrings) as one site in site/
docs: $(STAMP)
	$(BIN)/python -m pip install -q -e '.[docs]'
	$(BIN)/python -m mkdocs build --strict

# the refactoring guard: three end-to-end outputs compared with bench/golden/golden.json
golden: $(STAMP)
	$(BIN)/python bench/golden.py check

bench: $(STAMP)
	$(BIN)/python bench/run.py

# redins against pyins on data made by others (bench/data/SOURCE.md); needs the bench extra
bench-foreign: $(STAMP)
	$(BIN)/python -m pip install -q -e '.[bench]'
	$(BIN)/python bench/foreign.py --out BENCHMARKS.md --placements --realizations 8
	cd bench && ../$(BIN)/python foreign_drive.py --out ../BENCHMARKS.md --placements

clean:
	rm -rf $(VENV) build site src/*.egg-info .pytest_cache
