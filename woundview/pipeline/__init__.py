"""Stages chained: capture → keyframes → registration → fusion → meshing → segmentation → transfer → measurement.

Every entry point takes a ``progress(message, fraction)`` callback; nothing here
imports viser or a progress-bar library.
"""
