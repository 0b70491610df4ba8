"""Falsification campaigns."""
