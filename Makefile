# Two commands matter: `make demo` and `make test`. Both set up .venv on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-$(shell cat pyproject.toml | cksum | cut -d' ' -f1)

.PHONY: demo test lint bench soak clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install --quiet --upgrade pip
	@$(PY) -m pip install --quiet -e '.[test]'
	@$(PY) -m analysis.prebuild
	@rm -f $(VENV)/.installed-*
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/gonio demo --out demo-output

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: $(STAMP) lint
	@$(PY) -m pytest -n 2 -q; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: no tests ran: failing"; exit 1; fi; exit $$rc

bench: $(STAMP)
	$(PY) bench/run_all.py

soak: $(STAMP)
	$(PY) bench/soak.py

clean:
	rm -rf $(VENV) demo-output .pytest_cache
