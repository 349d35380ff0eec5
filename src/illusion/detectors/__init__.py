"""Receiver-side detectors: filled in by the detectors work."""
