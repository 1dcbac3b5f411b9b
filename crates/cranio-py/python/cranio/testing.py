"""Synthetic models for tests, examples and timing (``cranio::fit::synthetic``)."""

from ._cranio import random_core_model, synthetic_model

__all__ = ["random_core_model", "synthetic_model"]
