# The two commands of the README: `make demo` (the main job, small built-in default) and
# `make test`. Each sets up .venv on first use with the machine's python3.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DOCS_STAMP := $(VENV)/.docs-installed

.PHONY: demo test test-slow lint docs bench gpu-check gpu-check-dry clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,doom]'
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m experiments.demo

test: $(STAMP)
	$(PY) -m pytest -q -n auto --dist loadgroup

test-slow: $(STAMP)
	$(PY) -m pytest -q -n auto -m slow

lint: $(STAMP)
	$(VENV)/bin/ruff check .

$(DOCS_STAMP): $(STAMP) pyproject.toml
	$(PY) -m pip install --quiet -e '.[docs]'
	touch $(DOCS_STAMP)

# The documentation site (mkdocs.yml, docs/) into site/; --strict fails on any warning.
docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

bench: $(STAMP)
	$(PY) -m experiments.bench.bench_data

# The prepared device check, on a machine whose python already has JAX with CUDA (no venv,
# nothing installed): results under results_gpu/<device>/ as it goes.
gpu-check:
	PYTHONPATH=. $(PYTHON) -m experiments.gpu_check

gpu-check-dry: $(STAMP)
	$(PY) -m experiments.gpu_check --dry-run --out /tmp/jgppn-gpu-check-dry

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
