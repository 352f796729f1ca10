"""Rigid endoscope model and tip/camera frame conventions."""
