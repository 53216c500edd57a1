# csglab: `make lab` opens the notebooks, `make test` runs every test and notebook.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.csglab-installed
JUPYTER_ARGS ?=
# root (containers, CI) needs --allow-root; nobody else gets it
ROOT_FLAG := $(if $(filter 0,$(shell id -u)),--allow-root,)
# Headless rendering for pyvista / VTK (EGL, no display), quick sizes for the notebook tests.
TEST_ENV := CSGLAB_QUICK=1 VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow PYVISTA_OFF_SCREEN=true \
	MPLBACKEND=Agg PYTHONHASHSEED=0

.PHONY: lab test unit notebooks lint bench clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

lab: $(STAMP)
	$(BIN)/jupyter lab --notebook-dir=notebooks $(ROOT_FLAG) $(JUPYTER_ARGS)

test: unit notebooks

unit: $(STAMP)
	$(TEST_ENV) $(BIN)/pytest tests

notebooks: $(STAMP)
	$(TEST_ENV) $(BIN)/pytest --nbval-lax notebooks

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	@for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b; done

clean:
	rm -rf $(VENV) .pytest_cache
