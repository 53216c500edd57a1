# conda env create -f environment.yml && conda activate csglab
# (pip users: `make lab` / `make test` create .venv from pyproject.toml instead)
name: csglab
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -e .[dev]
