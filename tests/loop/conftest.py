"""The loop (hpfc_hil/loop/): the supervisor, the requests and faults, the loop through the bus in lockstep.

Run these alone: ``.venv/bin/python -m pytest tests/loop`` (the fixtures every
folder shares are in tests/conftest.py; the helpers beside it are on ``pythonpath``)."""
