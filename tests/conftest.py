"""Shared test fixtures.

``benches/`` is put on ``sys.path`` so tests and benchmarks render frames
with the same generator (``benches/synthetic_frame.py``).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

BENCHES = Path(__file__).resolve().parent.parent / "benches"
if str(BENCHES) not in sys.path:
    sys.path.insert(0, str(BENCHES))

import synthetic_frame  # noqa: E402  (needs the path above)


@pytest.fixture(scope="session")
def small_frame() -> synthetic_frame.Frame:
    """A seeded 424x240 uint16 (mm) table-with-objects frame (fast to process)."""
    return synthetic_frame.render(424, 240, seed=3)


@pytest.fixture(scope="session")
def noisy_frame() -> synthetic_frame.Frame:
    """Like ``small_frame`` with twice the D435 noise."""
    return synthetic_frame.render(424, 240, seed=4, noise_scale=2.0)


@pytest.fixture
def rng() -> np.random.Generator:
    """A freshly seeded generator, so every test sees the same numbers."""
    return np.random.default_rng(12345)


@pytest.fixture(scope="module")
def ycb_root() -> str:
    """The YCB meshes' folder (``../shared/ycb`` or ``POINTGRASP_YCB_DIR``): a test
    that needs them skips without them, except under CI, where that fails."""
    from pointgrasp import synth

    root = synth.ycb_dir()
    if not (root / "objects.json").is_file():
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(
                f"YCB meshes missing at {root}: CI=true requires them (set POINTGRASP_YCB_DIR)"
            )
        pytest.skip(f"YCB meshes not found at {root}; set POINTGRASP_YCB_DIR to run these tests")
    return str(root)
