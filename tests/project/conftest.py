"""The project as a whole: its layering, its README and docs, its packaging, its tools'
help and the tests' own process helper.

Run these alone: ``.venv/bin/python -m pytest tests/project`` (the fixtures every
folder shares are in tests/conftest.py; the helpers beside it are on ``pythonpath``)."""
