# The two commands of the README: `make demo` (the main job) and `make test` (what CI runs).
#
# Both set up a virtual environment first: VENV (default .venv in this folder) is created with
# BOOTSTRAP (python3, 3.11 or newer) when it does not exist, and the package is installed into
# it. PY=/path/to/python uses another interpreter's environment instead (a venv you made);
# the folder of PY comes first on PATH, so `momworld` is that environment's script.
BOOTSTRAP ?= python3
VENV ?= .venv
PY ?= $(VENV)/bin/python
# the CPU build; on a GPU machine install your torch build into the venv first, or pass
# TORCH="torch" to keep the one that is there
TORCH ?= torch==2.13.0
# the package's extras to install; CI adds ray (`.ci/run`), so its Ray tests run there (without
# it they skip)
EXTRAS ?= test
# the folder of PY's scripts, found when a recipe runs (after the venv exists)
BIN = $(shell $(PY) -c 'import os, sys; print(os.path.dirname(sys.executable))' 2>/dev/null \
	|| dirname "$(abspath $(PY))")
RUN = PATH="$(BIN):$$PATH"

.PHONY: setup demo test venv
venv:
	@if [ "$(PY)" = "$(VENV)/bin/python" ] && [ ! -x "$(PY)" ]; then \
		echo "setup: creating the virtual environment $(VENV) ($(BOOTSTRAP) -m venv)"; \
		$(BOOTSTRAP) -m venv "$(VENV)"; \
	fi
	@$(PY) -c 'import sys; assert sys.version_info >= (3, 11), sys.version' \
		|| { echo "setup: $(PY) is older than Python 3.11" >&2; exit 1; }

setup: venv
	@echo "setup: installing $(TORCH) into $(BIN) (about 200 MB; under a minute from a local"\
	      "wheel, a few minutes from PyPI)"
	$(PY) -m pip install --disable-pip-version-check --progress-bar off "$(TORCH)"
	@echo "setup: installing momworld and its dependencies (Lightning, SUMO, shapely, ...;"\
	      "about a minute)"
	$(PY) -m pip install --disable-pip-version-check --progress-bar off -e ".[$(EXTRAS)]"
	$(PY) -m pip install --disable-pip-version-check --progress-bar off --no-deps \
		"nuscenes-devkit==1.2.0"  # its metadata pins numpy<2 (see pyproject's nuscenes extra)
	@echo "setup: done; momworld is $(BIN)/momworld"

demo: setup
	$(RUN) momworld demo

# end-to-end smoke test (the quick demo), then the test suite; pytest's exit status 5 (no test
# collected) is a failure with its own message
test: setup
	$(RUN) momworld demo --quick --out runs/ci-demo
	$(RUN) $(PY) -m pytest || { rc=$$?; if [ $$rc -eq 5 ]; then \
		echo "test: pytest collected no tests" >&2; fi; exit $$rc; }
