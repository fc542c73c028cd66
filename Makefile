# The two set-up commands of the README. Both create .venv if it is missing,
# install the project with the pinned versions of constraints.txt, then run.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test install clean

install: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[dev,bench]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/jaxgrasp table2
	$(VENV)/bin/jaxgrasp fig6 --config configs/fig6.toml --restart

# The suite runs on every core (pytest-xdist, one worker per core, a test
# module per worker at a time), the long modules first (tests/conftest.py:
# LONGEST_FIRST; --no-loadscope-reorder keeps that order).
test: $(STAMP)
	$(PY) -m pytest -n auto --dist loadfile --no-loadscope-reorder --durations=40

clean:
	rm -rf $(VENV) build *.egg-info
