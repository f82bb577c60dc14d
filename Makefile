# The README's two commands are `make demo` (set up, then the main job) and `make test` (set up,
# then the default test suite). Both run the idempotent set-up first.
.PHONY: setup demo test test-slow doctor

PY := .venv/bin/python

setup:
	bash scripts/setup.sh

demo: setup
	.venv/bin/geoalign demo

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q --runslow

doctor: setup
	.venv/bin/geoalign doctor
