"""The daemon's service (hpfc_hil/service/): its two processes, the channels between them, the
command path, access control, recovery; many of these start daemons as processes.

Run these alone: ``.venv/bin/python -m pytest tests/service`` (the fixtures every
folder shares are in tests/conftest.py; the helpers beside it are on ``pythonpath``)."""
