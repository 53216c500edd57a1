# csglab: `make lab` opens the notebooks, `make test` runs every test and notebook.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.csglab-installed
JUPYTER_ARGS ?=
# root (containers, CI) needs --allow-root; nobody else gets it
ROOT_FLAG := $(if $(filter 0,$(shell id -u)),--allow-root,)
# Headless rendering for pyvista / VTK (EGL, no display), quick sizes for the notebook tests.
# FULL_ENV: the same without CSGLAB_QUICK, for the notebooks at their full classroom setting.
# OMP_WAIT_POLICY=PASSIVE: OpenMP threads sleep instead of spinning while they wait, which keeps the C kernel
# and torch from slowing each other down many-fold on a busy CPU (measured: a playground fit 66 s -> 3 s).
FULL_ENV := VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow PYVISTA_OFF_SCREEN=true MPLBACKEND=Agg PYTHONHASHSEED=0 \
	OMP_WAIT_POLICY=PASSIVE
TEST_ENV := CSGLAB_QUICK=1 $(FULL_ENV)

.PHONY: lab test test-full unit notebooks lint bench clean zoo demo gltf-validator

# the C kernels are built by pip install (setup.py): a changed source rebuilds them
$(STAMP): pyproject.toml setup.py $(wildcard csglab/kernels/*.c csglab/kernels/*.h)
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

lab: $(STAMP)
	$(BIN)/jupyter lab --notebook-dir=notebooks $(ROOT_FLAG) $(JUPYTER_ARGS)

# the playground as a web app (Voilà, no code shown): make demo DEMO_PORT=8900 DEMO_IP=0.0.0.0
# (passive OpenMP waits: on a busy CPU spinning threads made a fit ~20x slower)
DEMO_PORT ?= 8866
DEMO_IP ?= localhost
demo: $(STAMP)
	@echo "csglab playground: http://$(DEMO_IP):$(DEMO_PORT)/  (Ctrl-C stops it)"
	OMP_WAIT_POLICY=$${OMP_WAIT_POLICY:-PASSIVE} $(BIN)/voila demo/playground.ipynb --no-browser --port=$(DEMO_PORT) --Voila.ip=$(DEMO_IP) \
		--Voila.port_retries=0

# Khronos glTF validator (npm) for tests/test_glb.py, into the venv; needs Node.js and npm
GLTF_VALIDATOR := $(VENV)/node/node_modules/gltf-validator/package.json
gltf-validator: $(GLTF_VALIDATOR)
$(GLTF_VALIDATOR):
	npm install --silent --no-audit --no-fund --prefix $(VENV)/node gltf-validator@2.0.0-dev.3.10

test: unit notebooks

unit: $(STAMP)
	$(TEST_ENV) $(BIN)/pytest tests

notebooks: $(STAMP)
	$(TEST_ENV) $(BIN)/pytest --nbval-lax notebooks

# every notebook at its full setting (no CSGLAB_QUICK): what a classroom runs; see the README's run times
test-full: $(STAMP)
	$(FULL_ENV) $(BIN)/pytest --nbval-lax notebooks

lint: $(STAMP)
	$(BIN)/ruff check .

# the speed benchmarks, one JSON line each, also appended to bench/results/speed.jsonl (see bench/README.md;
# the studies -- bench_descent, bench_negatives, bench_faces, bench_ensemble --study -- run for hours: by hand)
SPEED_BENCHES := data scan polish render score ensemble train playground regression
bench: $(STAMP)
	@for b in $(SPEED_BENCHES); do echo "== bench/bench_$$b.py" >&2; \
		out=$$(OMP_WAIT_POLICY=PASSIVE $(BIN)/python bench/bench_$$b.py) || exit 1; \
		echo "$$out" | tail -n 1 | tee -a bench/results/speed.jsonl; done

# The pretrained zoo shipped in csglab/pretrained/zoo.pt, reproduced from scratch (csglab.zoonet: one shared
# encoder with a head for each of the paper's 18 configurations, the shipped zoo's settings and steps unless
# ZOO_STEPS is given). It prints beforehand how long that takes at the shipped zoo's measured pace; interrupt and
# rerun to resume. The per-configuration networks of the paper's protocol: `python -m csglab train-zoo`.
ZOO_STEPS ?=
zoo: $(STAMP)
	OMP_WAIT_POLICY=$${OMP_WAIT_POLICY:-PASSIVE} $(BIN)/python -m csglab.zoonet \
		--out "$${CSGLAB_CACHE:-$$HOME/.cache/csglab}/zoo_shared" $(if $(ZOO_STEPS),--steps $(ZOO_STEPS),)

clean:
	rm -rf $(VENV) .pytest_cache build csglab/_kernel_*.so
