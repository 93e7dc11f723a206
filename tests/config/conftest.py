"""The config files and their loaders (hpfc_hil/config/, config/, config/schema/).

Run these alone: ``.venv/bin/python -m pytest tests/config`` (the fixtures every
folder shares are in tests/conftest.py; the helpers beside it are on ``pythonpath``)."""
