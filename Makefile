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

# For now: generate the embedded synthetic default and describe it; the full
# online loop replaces this once `t2m run` lands.
demo: setup
	$(BIN)/t2m synth $(DEMO)/scene --frames 40 --size 320x256 --deform tool --motion intermittent --seed 0 --overwrite
	$(BIN)/t2m info $(DEMO)/scene

test: setup
	$(BIN)/python -m pytest $(PYTEST_ARGS) tests

bench: setup
	$(BIN)/python tools/bench_synthetic.py --out $(DEMO)/bench

clean:
	rm -rf $(DEMO) build *.egg-info .pytest_cache
