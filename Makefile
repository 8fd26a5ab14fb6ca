# Set-up and everyday commands. Every target creates or updates .venv from pyproject.toml by itself.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test bench soak clean

install: $(STAMP)

# Re-install when the project or its set of packages changes (the editable install maps packages).
$(STAMP): pyproject.toml $(wildcard */__init__.py)
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

demo: install
	$(BIN)/wristctl demo

test: install
	$(BIN)/python -m pytest -q

bench: install
	@for b in $(filter-out bench/common.py bench/__init__.py bench/soak.py,$(wildcard bench/*.py)); do echo "== $$b"; $(BIN)/python $$b || exit 1; done
	@echo "== bench/soak.py (60 s; make soak runs 10 minutes)"; $(BIN)/python bench/soak.py --seconds 60

soak: install
	$(BIN)/python bench/soak.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
