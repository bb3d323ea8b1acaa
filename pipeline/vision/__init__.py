"""Measurement from video: marker tracking, pixel-to-millimetre calibration, and Tracker import."""
