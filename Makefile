# The two commands of the README:  make demo   and   make test
# Each sets up everything (Debian libraries, a virtual environment) and is idempotent.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: demo test test-blender sysdeps bench clean

sysdeps:
	@bash scripts/sysdeps.sh

$(STAMP): pyproject.toml scripts/sysdeps.sh Makefile
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "Python >= 3.11 is needed (PYTHON=$(PYTHON))")'
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test]"
	@# pyrender pins PyOpenGL 3.1.0, which cannot use OSMesa on Python 3.11; 3.1.10 works.
	$(BIN)/python -m pip install -q "PyOpenGL==3.1.10" 2>&1 | grep -v "dependency resolver\|pyrender .* requires PyOpenGL" || true
	$(BIN)/python -c "import OpenGL, pyrender, open3d, pymeshlab, numba; assert OpenGL.__version__ == '3.1.10'"
	@touch $(STAMP)

demo: sysdeps $(STAMP)
	$(BIN)/python -m track.demo --out demo-out

# Two pytest workers, one module each (its fixtures stay shared): the suite is mostly single-threaded,
# so on two cores it takes 6 minutes instead of 10.5. PYTEST_WORKERS=0 runs it in one process.
PYTEST_WORKERS ?= 2
test: sysdeps $(STAMP)
	$(BIN)/python -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile --durations=10 $(PYTEST_ARGS)

# Blender loading our exports back (tests/test_blender.py; it skips in `make test`, which has no
# Blender). Blender as a Python module (bpy 4.5, 370 MB, Python 3.11) in a venv of its own, since
# it pins its own NumPy.
BLENDER_VENV := .venv-blender
BLENDER_PYTHON_BASE ?= python3.11
$(BLENDER_VENV)/.installed:
	@test -x $(BLENDER_VENV)/bin/python || $(BLENDER_PYTHON_BASE) -m venv $(BLENDER_VENV)
	$(BLENDER_VENV)/bin/python -m pip install -q "bpy>=4.2,<5"
	@touch $@
test-blender: sysdeps $(STAMP) $(BLENDER_VENV)/.installed
	BLENDER_PYTHON=$(BLENDER_VENV)/bin/python $(BIN)/python -m pytest -q tests/test_blender.py

bench: sysdeps $(STAMP)
	$(BIN)/python benchmarks/synth_speed.py
	$(BIN)/python benchmarks/recon_build.py
	@echo "stage two (long): $(BIN)/python benchmarks/track_compare.py --frames 150"

clean:
	rm -rf $(VENV) $(BLENDER_VENV) demo-out .pytest_cache
