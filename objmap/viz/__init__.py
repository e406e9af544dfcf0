"""Visualisation of mapping runs (optional: the ``viz`` extra)."""
