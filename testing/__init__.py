"""Test helpers shared across the test suite (fake devices, small simulated sessions, synthetic
sweeps). Importable as ``rigcal.testing``; the product itself never imports it."""
