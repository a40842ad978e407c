# The two entry points of the README. Both set up .venv on first use (scripts/bootstrap.sh): the demo with only
# what it needs (the core), the tests with every extra they use, Chromium and pdflatex.
VENV ?= .venv
RB := $(VENV)/bin/regbench

.PHONY: setup setup-demo demo test lint bench

setup:
	@scripts/bootstrap.sh test

setup-demo:
	@scripts/bootstrap.sh demo

# A benchmark of point-to-plane ICP on 50 simulated LiDAR pairs, then its report (tables + ECDF plots).
demo: setup-demo
	$(RB) run --method icp-p2l --split sim --limit 50 --out runs/demo-icp-p2l-sim --resume
	$(RB) report runs/demo-icp-p2l-sim --out reports/demo.md
	@cat reports/demo.md

test: setup
	$(VENV)/bin/python -m pytest -q

# ruff, with the rules and line length of pyproject.toml ([tool.ruff]); CI runs it before the tests.
lint: setup
	$(VENV)/bin/ruff check regbench tests benchmarks scripts examples

# Speed and scale measurements (minutes; not part of the test suite). Figures: benchmarks/README.md.
bench: setup
	@for script in benchmarks/bench_*.py; do echo "== $$script"; $(VENV)/bin/python $$script || exit 1; done
