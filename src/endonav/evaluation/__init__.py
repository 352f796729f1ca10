"""Examination evaluation: surface samples, what the camera observed, coverage, agreement, registration."""
