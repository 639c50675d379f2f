# The README's two commands: `make demo` and `make test`. Each sets itself up.
VENV  ?= .venv
BIN   := $(VENV)/bin
STAMP := $(VENV)/.t2m-setup
DEMO  ?= demo_out
PYTEST_ARGS ?= -q

.PHONY: setup demo test bench clean

setup: $(STAMP)

$(STAMP): setup.py tools/setup_env.sh
	VENV=$(VENV) bash tools/setup_env.sh
	@touch $(STAMP)

# The main job on the embedded synthetic default: synth -> t2m run -> summary + plots.
demo: setup
	OMP_WAIT_POLICY=PASSIVE $(BIN)/t2m demo --out $(DEMO)

test: setup
	$(BIN)/python -m pytest $(PYTEST_ARGS) tests

bench: setup
	$(BIN)/python tools/bench_synthetic.py --out $(DEMO)/bench

clean:
	rm -rf $(DEMO) build *.egg-info .pytest_cache
