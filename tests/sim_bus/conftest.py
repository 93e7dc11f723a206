"""The emulator (sim_bus/): the devices, the plants and their physics.

Run these alone: ``.venv/bin/python -m pytest tests/sim_bus`` (the fixtures every
folder shares are in tests/conftest.py; the helpers beside it are on ``pythonpath``)."""
