# The README's two commands: `make demo` and `make test`. Each sets itself up.
VENV  ?= .venv
BIN   := $(VENV)/bin
STAMP := $(VENV)/.t2m-setup
DEMO  ?= demo_out
PYTEST_ARGS ?= -q

.PHONY: setup demo test bench bench-quick clean

setup: $(STAMP)

$(STAMP): setup.py tools/setup_env.sh
	VENV=$(VENV) bash tools/setup_env.sh
	@touch $(STAMP)

# The main job on the embedded synthetic default: synth -> t2m run -> summary + plots.
demo: setup
	OMP_WAIT_POLICY=PASSIVE $(BIN)/t2m demo --out $(DEMO)

# Lint and complexity limits (ruff.toml) first, then the suite.
test: setup
	$(BIN)/ruff check .
	$(BIN)/python -m pytest $(PYTEST_ARGS) tests

# The paper-table analogues on the synthetic suite -> docs/benchmarks.md (tools/reproduce.py).
bench: setup
	OMP_WAIT_POLICY=PASSIVE $(BIN)/python tools/reproduce.py

bench-quick: setup
	OMP_WAIT_POLICY=PASSIVE $(BIN)/python tools/reproduce.py --quick

clean:
	rm -rf $(DEMO) build *.egg-info .pytest_cache
