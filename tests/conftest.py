"""Shared pytest fixtures."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded random generator, so every property test is reproducible."""
    return np.random.default_rng(20261213)


# Shared ROS fixtures (tests/ros_helpers.py): rewrite their asserts like the tests' own.
pytest.register_assert_rewrite("ros_helpers")
