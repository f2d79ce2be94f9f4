"""PointGrasp: real-time point-cloud grasp detection for soft robotic gloves.

The geometry core lives in :mod:`pointgrasp.geometry` (Rust, via the private
``pointgrasp._core`` extension); errors in :mod:`pointgrasp.errors`.
"""

from pointgrasp._core import __version__
from pointgrasp.errors import (
    DegenerateInputError,
    InternalError,
    InvalidInputError,
    NoModelFoundError,
    PointGraspError,
)
from pointgrasp.geometry import get_num_threads, set_num_threads

__all__ = [
    "DegenerateInputError",
    "InternalError",
    "InvalidInputError",
    "NoModelFoundError",
    "PointGraspError",
    "__version__",
    "get_num_threads",
    "set_num_threads",
]
