"""Fixtures of the pipeline tests: ``twin_processed`` lives in ``tests/conftest.py``."""
