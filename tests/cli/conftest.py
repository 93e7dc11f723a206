"""The ``hpfc`` verbs (hpfc_hil/cli/): flags, errors and exit codes, the bus and identify verbs.

Run these alone: ``.venv/bin/python -m pytest tests/cli`` (the fixtures every
folder shares are in tests/conftest.py; the helpers beside it are on ``pythonpath``)."""
