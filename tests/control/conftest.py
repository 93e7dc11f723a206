"""The control core (hpfc_hil/control/): the paper's blocks and the force law, pure, in-process.

Run these alone: ``.venv/bin/python -m pytest tests/control`` (the fixtures every
folder shares are in tests/conftest.py; the helpers beside it are on ``pythonpath``)."""
