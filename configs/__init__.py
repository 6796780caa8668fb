"""The default configuration files, installed as the package data of
``aamr_pipeline.configs`` (pyproject.toml maps that package to this folder) and read
through ``importlib.resources`` (aamr_pipeline.config)."""
