# For conda readers: conda env create -f environment.yml && conda activate vslib
# Versions follow constraints.txt (the ones the figures were made with); pip and
# constraints.txt remain the reference install (make venv).
name: vslib
channels:
  - conda-forge
dependencies:
  - python=3.11
  - numpy=2.4.6
  - scipy=1.17.1
  - matplotlib=3.11.2
  - control=0.10.2
  - pyyaml=6.0.4
  - pydantic=2.14.4
  - threadpoolctl=3.8.0
  - papermill=2.7.0
  - ipykernel=7.4.0
  - nbformat=5.11.1
  - dask=2026.8.0
  - distributed=2026.8.0
  - pyarrow=26.0.1
  - tqdm=4.70.1
  - pip
  - pip:
      - -e .[test,notebooks,book,lab,pybullet,sweeps,fast]
