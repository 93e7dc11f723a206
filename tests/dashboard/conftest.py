"""The dashboard (hpfc_hil/dashboard/): telemetry to Rerun and MCAP, the web viewer.

Run these alone: ``.venv/bin/python -m pytest tests/dashboard`` (the fixtures every
folder shares are in tests/conftest.py; the helpers beside it are on ``pythonpath``)."""
