# Two commands: `make reproduce` (the main job) and `make test`.
# Both create .venv with python3 -m venv if missing and install casmm
# (editable) with what they need; re-running is quick once set up.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.casmm-installed
PYTEST_ARGS ?=
# make test splits the suite over TEST_WORKERS processes by test file (pytest-xdist --dist loadfile:
# a file's module fixtures are built once). The compile cache is safe for concurrent processes
# (casmm/compiled.py: a lock per entry). TEST_WORKERS=0 runs in this process.
TEST_WORKERS ?= 2

.PHONY: all setup test test-all check-slow reproduce compare bench docs clean

all: test

$(PY):
	$(PYTHON) -m venv $(VENV)

# re-install only when the dependency list changes; constraints.txt pins the versions results/
# was generated with (pyproject.toml keeps ranges)
$(STAMP): pyproject.toml constraints.txt | $(PY)
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[test]'
	@touch $@

setup: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -m "not slow" -n $(TEST_WORKERS) --dist loadfile $(PYTEST_ARGS)

test-all: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

# the slow variants alone (kill tests of tune and the gain study, 12 s engine runs, ...)
check-slow: $(STAMP)
	$(PY) -m pytest -m slow $(PYTEST_ARGS)

# the paper's study, the six studies and the sweep, as a dependency graph on REPRODUCE_JOBS workers
# (studies/reproduce_all.py; `--list` prints the steps and their commands): a step starts when the
# steps whose results/ files it reads have finished. The gain study writes results/tuned_gains.json,
# gain_study.csv and gain_study_tuned.json (read by the proved bounds, the embedded and engine
# studies); the shipping study writes results/shipped_gains.json (read by the embedded study). Each
# step resumes from its cache; its output goes, prefixed with its name, to the terminal and to
# build/reproduce/STEP.log; the first failure stops the run; the wall and CPU time of every step and
# the total are printed at the end (and written to build/reproduce/timing.md). The sweep here is
# 2,000 samples; the full 10,000 is
# `casmm sweep robustness-c2 --out build/sweep-robustness-c2 --report-to results --report-name sweep_full`.
SWEEP_N ?= 2000
REPRODUCE_JOBS ?= 2
reproduce: $(STAMP)
	$(PY) studies/reproduce_all.py --jobs $(REPRODUCE_JOBS) --sweep-n $(SWEEP_N)

# after reproduce: every metric of the regenerated results/ against the committed ones (git show
# $(COMPARE_REF):results/FILE), bit for bit; exclusions (timings, the Nelder-Mead baseline) are
# listed in casmm/report/compare.py. Exit status 1 on any difference.
COMPARE_REF ?= HEAD
compare: reproduce
	$(PY) studies/compare_results.py --results results --ref $(COMPARE_REF)

bench: $(STAMP)
	$(PY) -m casmm bench --out results

# the site: API reference, CLI reference, task guides, theory notes, executed notebooks (docs/conf.py);
# warnings are errors (a public name without a docstring, a broken reference, a failing notebook).
# tests/test_docs.py runs the same build in `make test`.
DOCS_OUT ?= build/docs
docs: $(STAMP)
	$(PY) -m sphinx -b html -W --keep-going -n docs $(DOCS_OUT)/html
	@echo "open $(DOCS_OUT)/html/index.html"

clean:
	rm -rf build .pytest_cache
