"""The experiments (hpfc_hil/experiments/, hpfc_hil/calibration/): metrics, figures, the
reproduction, the fits and the sweeps.

Run these alone: ``.venv/bin/python -m pytest tests/experiments`` (the fixtures every
folder shares are in tests/conftest.py; the helpers beside it are on ``pythonpath``)."""
