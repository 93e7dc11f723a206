"""The driver layer (drivers/): frames, units, CiA 402 bring-up and shutdown, EDS, bus load.

Run these alone: ``.venv/bin/python -m pytest tests/drivers`` (the fixtures every
folder shares are in tests/conftest.py; the helpers beside it are on ``pythonpath``)."""
