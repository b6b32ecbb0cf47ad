# Two commands do all the set-up:  `make demo`  and  `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench bench-each docs clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[all,dev,docs]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/gridkit demo --out out

test: $(STAMP)
	$(BIN)/python -m pytest -q tests
	$(BIN)/python -m pytest -q -p no:cacheprovider --doctest-modules gridkit
	$(BIN)/python -m pytest -q -p no:cacheprovider --nbval-lax --nbval-sanitize-with notebooks/sanitize.cfg notebooks

lint: $(STAMP)
	$(BIN)/ruff check gridkit tests benchmarks scripts conftest.py

# the documentation site: docs/*.md, the API reference and the notebooks (executed here), into
# build/docs/index.html; any warning, broken reference or notebook cell error fails it
docs: $(STAMP)
	rm -rf build/docs build/docs-doctrees
	$(BIN)/sphinx-build -W --keep-going -n -q -b html -d build/docs-doctrees docs build/docs

# one table with every figure of issue 14 and its target (the anchors need the bench extra)
bench: $(STAMP)
	$(BIN)/python -m pip install -q -e ".[bench]"
	$(BIN)/python benchmarks/summary.py

# every benchmark script on its own, with its detail
bench-each: $(STAMP)
	for b in benchmarks/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out build .pytest_cache
