"""PointGrasp's exception hierarchy.

Every error the geometry core raises derives from :class:`PointGraspError`,
itself a :class:`ValueError`, and names the argument or stage at fault::

    PointGraspError(ValueError)
    ├── InvalidInputError      wrong shape, dtype, contiguity or value
    ├── DegenerateInputError   too few points, or points that define no geometry
    ├── NoModelFoundError      RANSAC / shape fitting found nothing acceptable
    └── InternalError          a bug in the core (a caught Rust panic)
"""

from pointgrasp._core import (
    DegenerateInputError,
    InternalError,
    InvalidInputError,
    NoModelFoundError,
    PointGraspError,
)

__all__ = [
    "DegenerateInputError",
    "InternalError",
    "InvalidInputError",
    "NoModelFoundError",
    "PointGraspError",
]
