"""PointGrasp: real-time point-cloud grasp detection for soft robotic gloves.

``pointgrasp.Pipeline(config).process(depth, intrinsics, color=None, gravity=None)``
turns one depth frame into a :class:`FrameResult`. The geometry core lives in
:mod:`pointgrasp.geometry` (Rust, via the private ``pointgrasp._core`` extension);
errors in :mod:`pointgrasp.errors`; synthetic data in :mod:`pointgrasp.synth`; the
glove link in :mod:`pointgrasp.glove`; intent in :mod:`pointgrasp.intent`; camera
sources in :mod:`pointgrasp.sources`.
"""

from pointgrasp._core import __version__
from pointgrasp.config import PipelineConfig
from pointgrasp.errors import (
    DegenerateInputError,
    InternalError,
    InvalidInputError,
    NoModelFoundError,
    PointGraspError,
)
from pointgrasp.geometry import get_num_threads, set_num_threads
from pointgrasp.io import Intrinsics
from pointgrasp.pipeline import Pipeline
from pointgrasp.results import FrameResult, ObjectResult

__all__ = [
    "DegenerateInputError",
    "FrameResult",
    "InternalError",
    "Intrinsics",
    "InvalidInputError",
    "NoModelFoundError",
    "ObjectResult",
    "Pipeline",
    "PipelineConfig",
    "PointGraspError",
    "__version__",
    "get_num_threads",
    "set_num_threads",
]
