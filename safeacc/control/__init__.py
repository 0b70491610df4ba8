"""The controllers behind ``step(observation)``."""
