"""The ``safeacc`` command."""
