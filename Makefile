PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint format setup bench clean notebooks

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) (set PYTHON=python3.x, 3.11 or newer)"; exit 1; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[test]"
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/jamjax demo --out out/demo

test: $(STAMP) lint
	$(PY) -m pytest -q -rs

# every test of `make test` except those marked lammps (they load the lammps wheel) or notebook
# (tests/test_notebooks.py), and no lint; the markers are registered in pyproject.toml.
# Measured: 352 tests selected, 1001 s wall (17 min) on 2 shared cores at a load of about 7.
test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow and not lammps and not notebook"

# every notebook executed headless into out/notebooks/ (two read the outputs of `make demo`: run first if missing)
notebooks: $(STAMP)
	$(PY) -m pip install -q -e ".[notebooks]"
	test -f out/demo/aqs/summary.json -a -f out/demo/frictional/index.json || $(VENV)/bin/jamjax demo --out out/demo
	cd notebooks && for nb in *.ipynb; do \
		../$(PY) -m jupyter nbconvert --to notebook --execute --ExecutePreprocessor.timeout=3600 \
			--output-dir ../out/notebooks "$$nb" || exit 1; done

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff format .

bench: $(STAMP)
	$(PY) benchmarks/bench_neighbors.py
	$(PY) benchmarks/bench_aqs_lammps.py
	$(PY) benchmarks/bench_dem.py
	$(PY) benchmarks/bench_rigidity.py

clean:
	rm -rf out .pytest_cache
