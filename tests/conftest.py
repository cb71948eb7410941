"""Shared fixtures: the embedded machines, the reference vectors, seeded randomness."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calib import Geometry

# A copy of ../shared/reference: vectors from an independent implementation of the model.
REFERENCE = Path(__file__).resolve().parent / "reference"


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    return REFERENCE


@pytest.fixture(scope="session")
def design() -> Geometry:
    return Geometry.load("pmc-design")


@pytest.fixture(scope="session")
def reference_machine(reference_dir: Path) -> Geometry:
    return Geometry.load(reference_dir / "reference-machine.toml")


@pytest.fixture(scope="session")
def reference_poses(reference_dir: Path) -> dict[str, np.ndarray]:
    data = np.genfromtxt(reference_dir / "poses-and-encoders.csv", delimiter=",", names=True)
    return {
        "poses": np.column_stack([data[c] for c in ("wx_rad", "wy_rad", "wz_rad", "px_mm", "py_mm", "pz_mm")]),
        "dq": np.column_stack([data[f"dq{i}_mm"] for i in range(1, 7)]),
        "probe": np.column_stack([data[c] for c in ("probe_x_mm", "probe_y_mm", "probe_z_mm")]),
    }


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20030303)
