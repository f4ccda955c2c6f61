"""Inference: maps, indexes and localization with a trained model."""
