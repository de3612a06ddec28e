"""The pure numeric core: numpy, scipy and scikit-learn only.

Nothing here imports the web shell, the database layer or the settings; every parameter arrives as
an argument. An import-linter contract in pyproject.toml keeps that true.
"""
