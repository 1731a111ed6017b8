"""Vendor URDFs that the PyPI package example-robot-data ships, found where it puts them."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import pytest


def vendor_urdf(name: str) -> Path:
    """A URDF shipped by example-robot-data, e.g. ``ur10_robot.urdf``."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed (pip install -e .[test])")
    for f in dist.files or ():
        if str(f).endswith(f"ur_description/urdf/{name}"):
            return Path(dist.locate_file(f))
    pytest.skip(f"example-robot-data has no {name}")
