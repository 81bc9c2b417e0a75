PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: setup test core-install

$(VENV)/.installed: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# exact versions from constraints.txt; torch is pinned in the same command as torchrl so pip
	# never picks a CUDA build
	$(PY) -m pip install --quiet -c constraints.txt "torch==2.13.0" -e ".[all,test,docs]"
	touch $@

setup: $(VENV)/.installed

# pytest-xdist: one worker per core (-n auto)
test: setup
	$(PY) -m pytest -n auto

# the wheel with its core dependencies only, in a fresh venv: tdp-evaluate runs, tdp-generate names its extras
core-install:
	bash .ci/core_install.sh

# datasets made here live in the repo's .minari/ unless MINARI_DATASETS_PATH says otherwise
export MINARI_DATASETS_PATH ?= $(CURDIR)/.minari

.PHONY: demo
demo: setup
	$(PY) sota-implementations/tdp/demo.py

# the documentation (docs/): API reference, guides and the tutorials, executed; warnings are errors
.PHONY: docs
docs: setup
	$(VENV)/bin/sphinx-build -W --keep-going -b html docs build/docs
