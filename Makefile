# The two commands of the README: `make demo` (the main job) and `make test` (what CI runs).
PY ?= python3

.PHONY: setup demo test
setup:
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[test]"

demo: setup
	momworld demo

# end-to-end smoke test (the quick demo), then the test suite
test: setup
	momworld demo --quick --out runs/ci-demo
	$(PY) -m pytest
