# The two commands of the README: `make experiment` and `make test` (each sets up .venv/ first).
PY := .venv/bin/python
STAMP := .venv/.setup-stamp

.PHONY: setup experiment test bench

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup.sh
	bash scripts/setup.sh
	touch $@

experiment: setup
	$(PY) -m robotherd.experiment --policy sarsa

# Two worker processes (pytest-xdist): one per core of the 2-core machines the suite is sized for.
test: setup
	$(PY) -m pytest -q -n 2

bench: setup
	for b in benchmarks/bench_*.py; do $(PY) $$b || exit 1; done
