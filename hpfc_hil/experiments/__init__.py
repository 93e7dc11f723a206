"""Reproduction of the paper's experiments IV-B, IV-C, IV-D in the emulator: scenario
files, metrics, and the runner behind ``hpfc reproduce``."""
