# lie_regulator_ros: `make demo`, `make test`. Everything runs from ./.venv, created on
# first use from $(PYTHON) and requirements.txt; a stamp keyed on the install inputs
# makes later runs install nothing.

PYTHON ?= python3
SUPPORTED_PYTHONS := 3.11 3.12 3.13 3.14
comma := ,
space := $() $()
SUPPORTED_TEXT := $(subst $(space),$(comma)$(space),$(SUPPORTED_PYTHONS))
VENV := .venv
VPY := $(VENV)/bin/python
# A change to the install inputs reinstalls.
INSTALL_INPUTS := requirements.txt setup.py
INSTALL_HASH := $(shell cat $(INSTALL_INPUTS) 2>/dev/null | sha256sum | cut -c1-16)
STAMP := $(VENV)/.installed-$(INSTALL_HASH)
DEMO_CONFIG ?= config/paper_so3_backstepping.yaml
PYTEST_ARGS ?=

# ROS processes started by make targets stay on loopback.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
unexport ROS_STATIC_PEERS

SHELL := /bin/bash
.DEFAULT_GOAL := help
.PHONY: help venv demo test bench lint clean distclean

help:
	@echo 'make demo       run the paper SO(3) backstepping scenario ($(DEMO_CONFIG))'
	@echo 'make test       run the whole test suite (pytest)'
	@echo 'make bench      run the benchmarks (bench/run_all.py)'
	@echo 'make lint       ament_flake8 and ament_pep257'
	@echo 'make clean      remove build outputs and caches (keeps .venv)'
	@echo 'make distclean  clean, and remove .venv'
	@echo 'PYTHON=...      interpreter for a new .venv (default python3; CPython $(SUPPORTED_TEXT))'

# Internal: the interpreter check and the venv itself.
$(VPY):
	@command -v $(PYTHON) >/dev/null 2>&1 || { \
	  echo "error: '$(PYTHON)' not found; install CPython $(SUPPORTED_TEXT) or pass PYTHON=/path/to/python3.X" >&2; \
	  exit 1; }
	@$(PYTHON) -c 'import sys; ok = sys.implementation.name == "cpython" and "%d.%d" % sys.version_info[:2] in "$(SUPPORTED_PYTHONS)".split(); sys.exit(0 if ok else 1)' || { \
	  echo "error: $(PYTHON) is $$($(PYTHON) -c 'import platform; print(platform.python_implementation(), platform.python_version())' 2>/dev/null)," \
	       "but lie_regulator_ros needs CPython $(SUPPORTED_TEXT) (the ROS 2 Jazzy wheels on PyPI exist for cp310-cp314;" \
	       "numpy 2.4 / scipy 1.17 need >= 3.11). Use e.g. 'make test PYTHON=python3.12'." >&2; \
	  exit 1; }
	@echo "creating $(VENV) with $$($(PYTHON) -c 'import sys; print(sys.executable, sys.version.split()[0])')"
	$(PYTHON) -m venv $(VENV) || { rm -rf $(VENV); \
	  echo "error: '$(PYTHON) -m venv' failed (on Debian: apt-get install python3-venv)" >&2; exit 1; }

$(STAMP): | $(VPY)
	@$(VPY) -c 'import sys; ok = "%d.%d" % sys.version_info[:2] in "$(SUPPORTED_PYTHONS)".split(); sys.exit(0 if ok else 1)' || { \
	  echo "error: $(VENV) runs Python $$($(VPY) -c 'import platform; print(platform.python_version())'), not one of $(SUPPORTED_TEXT); run 'make distclean' first" >&2; \
	  exit 1; }
	$(VPY) -m pip install --disable-pip-version-check -r requirements.txt
	@# PEP 660 editable install: imports resolve to this source tree, and pip writes the
	@# console scripts to $(VENV)/bin (a legacy `setup.py develop` would follow
	@# setup.cfg [develop] script_dir and put them in $(VENV)/lib/lie_regulator_ros).
	$(VPY) -m pip install --disable-pip-version-check --no-deps --no-build-isolation --use-pep517 -e .
	@rm -f $(VENV)/.installed-*
	@touch $@

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/lie-regulator demo $(DEMO_CONFIG)

test: $(STAMP)
	@rc=0; $(VPY) -m pytest $(PYTEST_ARGS) || rc=$$?; \
	if [ $$rc -eq 5 ]; then echo 'error: pytest collected no tests' >&2; fi; \
	exit $$rc

bench: $(STAMP)
	@test -f bench/run_all.py || { echo 'error: bench/run_all.py does not exist yet' >&2; exit 1; }
	$(VPY) bench/run_all.py

lint: $(STAMP)
	$(VENV)/bin/ament_flake8
	$(VENV)/bin/ament_pep257 .

clean:
	rm -rf build install log .pytest_cache .hypothesis *.egg-info
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
