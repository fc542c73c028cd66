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

# The main suite runs on every core (pytest-xdist, one worker per core, a test
# module per worker at a time). The 500-LP solver-accuracy tests compile many
# programs; each runs in a process of its own (see tests/conftest.py), two at
# a time (compilation keeps one core busy each); make fails if any fails.
ACCURACY := $(PY) -m pytest tests/test_solver_accuracy.py
test: $(STAMP)
	$(PY) -m pytest -n auto --dist loadfile --durations=40 --ignore=tests/test_solver_accuracy.py
	$(ACCURACY) -k pdhg_float64 & first=$$!; $(ACCURACY) -k pdhg_float32; second=$$?; \
		wait $$first && test $$second -eq 0
	$(ACCURACY) -k "ipm or phase_one"

clean:
	rm -rf $(VENV) build *.egg-info
