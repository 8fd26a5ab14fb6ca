# Set-up and everyday commands. Every target creates or updates .venv from pyproject.toml by itself.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test test-long test-fast fuzz lint bench soak clean

install: $(STAMP)

# Re-install when the project or its set of packages changes (the editable install maps packages).
$(STAMP): pyproject.toml $(wildcard */__init__.py)
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@# the web console's tests drive Debian's headless Chromium (never a browser download); without it they are skipped
	@command -v chromium >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq chromium) >/dev/null 2>&1 \
		|| echo "chromium could not be installed: the web console's browser tests will be skipped"
	@touch $(STAMP)

demo: install
	$(BIN)/wristctl demo

test: install
	$(BIN)/python -m pytest -q -m "not long"

# The tests of a minute or more of real time (the 60 s recording).
test-long: install
	$(BIN)/python -m pytest -q -m long

# The logic tests: no zenoh sessions, no processes (about a minute).
test-fast: install
	$(BIN)/python -m pytest -q tests/unit

# The command-path fuzz at ten times the messages of `make test`.
fuzz: install
	WRISTCTL_FUZZ_EXAMPLES=1200 $(BIN)/python -m pytest -q tests/unit/controller/test_fuzz.py

# mypy reads the package as it is installed, wristctl.*: a tree of links under build/ gives it that layout.
TYPECHECK := build/typecheck
lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	@mkdir -p $(TYPECHECK)/wristctl
	@for d in config controller hal kinematics scenarios; do ln -sfn ../../../$$d $(TYPECHECK)/wristctl/$$d; done
	cd $(TYPECHECK) && $(CURDIR)/$(BIN)/mypy --config-file $(CURDIR)/pyproject.toml -p wristctl

# Every benchmark runs to the end and prints its figures; then the goals missed are listed (exit 1 if any).
bench: install
	$(BIN)/python bench/all.py

soak: install
	$(BIN)/python bench/soak.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
