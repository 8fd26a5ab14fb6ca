# Set-up and everyday commands. Every target creates or updates .venv by itself, from the lock
# (requirements.lock: exact versions and hashes of every package, the tools included).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
LOCK := requirements.lock
# pip-compile's options for the lock (`make lock`); tests/unit/test_lock.py holds the lock to pyproject.toml
LOCK_TOOL := pip-tools==7.7.0
LOCKENV := build/lockenv
LOCK_FLAGS := --quiet --generate-hashes --allow-unsafe --strip-extras --all-build-deps \
	--no-emit-index-url --no-emit-find-links --extra test --output-file $(LOCK)

.PHONY: install compiled demo test test-long test-fast fuzz lint lint-only lint-latest lock bench soak clean

install: $(STAMP)

# Re-install when the lock, the project or its set of packages changes (the editable install maps packages).
# Exactly the locked set, each file checked against its hash; then wristctl itself, resolving nothing.
$(STAMP): pyproject.toml $(LOCK) $(wildcard */__init__.py)
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --require-hashes --no-deps -r $(LOCK)
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	@# the web console's tests drive Debian's headless Chromium (never a browser download); without it they are skipped
	@command -v chromium >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq chromium) >/dev/null 2>&1 \
		|| echo "chromium could not be installed: the web console's browser tests will be skipped"
	@touch $(STAMP)

# The loop's hot modules compiled by mypyc into the cache, for exactly these sources (a no-op when built;
# a minute or two after an edit of one of them). Without a build they run interpreted (wristctl.compiled).
compiled: install
	$(BIN)/python -m wristctl.compiled build

demo: compiled
	$(BIN)/wristctl demo

test: compiled
	$(BIN)/python -m pytest -q -m "not long" --durations=15

# The tests of a minute or more of real time (the 60 s recording).
test-long: compiled
	$(BIN)/python -m pytest -q -m long

# The logic tests: no zenoh sessions, no processes (about a minute).
test-fast: compiled
	$(BIN)/python -m pytest -q tests/unit

# The command-path fuzz at ten times the messages of `make test`.
fuzz: compiled
	WRISTCTL_FUZZ_EXAMPLES=1200 $(BIN)/python -m pytest -q tests/unit/controller/test_fuzz.py

# mypy reads the package as it is installed, wristctl.*: a tree of links under build/ gives it that layout.
TYPECHECK := build/typecheck
lint: install
	@$(MAKE) --no-print-directory lint-only

# lint on whatever environment BIN names (`make lint-latest` gives it the newest releases)
lint-only:
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	@mkdir -p $(TYPECHECK)/wristctl
	@for d in config controller hal kinematics scenarios compiled teleop; do ln -sfn ../../../$$d $(TYPECHECK)/wristctl/$$d; done
	cd $(TYPECHECK) && $(CURDIR)/$(BIN)/mypy --config-file $(CURDIR)/pyproject.toml -p wristctl

# Upgrade the lock to the newest releases pyproject.toml allows (then `make test`, and commit both).
lock:
	@test -x $(LOCKENV)/bin/pip-compile || ($(PYTHON) -m venv $(LOCKENV) && $(LOCKENV)/bin/pip install --quiet $(LOCK_TOOL))
	$(LOCKENV)/bin/pip-compile --upgrade $(LOCK_FLAGS) pyproject.toml

# The newest releases pyproject.toml allows, in a throw-away environment: what they break in lint and the
# fast tests, which is what the next `make lock` has to fix.
lint-latest:
	PYTHON=$(PYTHON) bash .ci/lint-latest

# Every benchmark runs to the end and prints its figures; then the goals missed are listed (exit 1 if any).
bench: compiled
	$(BIN)/python bench/all.py

soak: compiled
	$(BIN)/python bench/soak.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache

# The documentation site (mkdocs-material) from docs/ into build/site; --strict fails on a broken link or page.
.PHONY: docs
docs: install
	$(BIN)/mkdocs build --strict

# Mutation testing of the safety code (mutmut, [tool.mutmut] in pyproject.toml; not part of `make test`): each
# mutant must be killed by the fast tests; prints the score per module and the survivors (docs/testing.md).
# `make mutate MODULES=controller/states.py` for some modules only; interpreted, as a mutant is never compiled.
.PHONY: mutate
mutate: install
	WRISTCTL_COMPILED=0 $(BIN)/python -m tests.support.mutate $(MODULES)
