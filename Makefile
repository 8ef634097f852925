# The two commands of the README.
PY ?= python3

.PHONY: setup demo test
setup:
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[test]"

demo: setup
	momworld demo

test: setup
	$(PY) -m pytest
