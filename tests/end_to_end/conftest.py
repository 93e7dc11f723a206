"""End to end: separate processes on a bus, the fault campaign, the stop-amid-flood stress.

Run these alone: ``.venv/bin/python -m pytest tests/end_to_end`` (the fixtures every
folder shares are in tests/conftest.py; the helpers beside it are on ``pythonpath``)."""
