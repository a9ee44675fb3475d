# Set-up and the two jobs of the README's Quick start. Python >= 3.11 with venv and pip.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= results

.PHONY: reproduce test bench clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,cluster,robot,qp,fast,ros,tables]'
	touch $@

reproduce: $(VENV)/.installed
	$(VENV)/bin/spherevs reproduce --out $(OUT)

test: $(VENV)/.installed
	$(PY) -m pytest

bench: $(VENV)/.installed
	$(VENV)/bin/spherevs bench

clean:
	rm -rf $(VENV) results
