# Set-up and the two jobs of the README's Quick start. Python >= 3.11 with venv and pip.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= results

.PHONY: reproduce test bench clean

# The extra `test` brings OpenCV's contrib build (cv2.omnidir / cv2.fisheye, for the cross-checks).
# Two OpenCV builds in one environment overwrite each other's cv2: if another build is there (an
# older venv, the extra `opencv`), remove it and reinstall the contrib build's files.
$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,cluster,robot,qp,fast,ros,ros-node,tables,mujoco]'
	$(PY) -c "import importlib.metadata as m, sys; sys.exit(any((d.metadata['Name'] or '').lower() in \
	('opencv-python', 'opencv-python-headless', 'opencv-contrib-python') for d in m.distributions()))" || \
	{ $(PY) -m pip uninstall -q -y opencv-python opencv-python-headless opencv-contrib-python; \
	  $(PY) -m pip install -q --force-reinstall --no-deps 'opencv-contrib-python-headless>=4.8'; }
	$(PY) -c "import cv2; cv2.omnidir, cv2.fisheye"
	touch $@

reproduce: $(VENV)/.installed
	$(VENV)/bin/spherevs reproduce --out $(OUT)

# the numba kernels compiled once first, the two groups in two processes (else each test worker and
# each command-line subprocess compiles those it meets: 5.6 instead of 4.6 minutes in a fresh clone),
# then one pytest worker per core (pytest-xdist, in the extra `test`)
test: $(VENV)/.installed
	$(PY) tools/compile_times.py --six --step --quiet & $(PY) tools/compile_times.py --imaging --quiet; wait
	$(PY) -m pytest -n auto

bench: $(VENV)/.installed
	$(VENV)/bin/spherevs bench

clean:
	rm -rf $(VENV) results
