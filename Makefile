# The two commands of the README: `make demo` and `make test` (lint with ruff, then pytest). Both build .venv on
# first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test bench clean

install: $(STAMP)

# Reinstalls only when the requirements or the system-package script change; a no-op otherwise.
$(STAMP): pyproject.toml tools/install_system_deps.sh tools/fetch_vl53l5cx.sh
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@$(BIN)/python -m pip install -q --upgrade pip
	@$(BIN)/python -m pip install -q -e '.[test,ray,firmware]'
	@sh tools/install_system_deps.sh
	@PYTHON=$(BIN)/python sh tools/fetch_vl53l5cx.sh cache/vl53l5cx
	@touch $(STAMP)

demo: install
	@$(BIN)/safegil demo

test: install
	@$(BIN)/ruff check .
	@SDL_VIDEODRIVER=dummy SDL_AUDIODRIVER=dummy MPLBACKEND=Agg $(BIN)/python -m pytest -q

bench: install
	@for f in benchmarks/*.py; do echo "== $$f"; $(BIN)/python $$f || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info
