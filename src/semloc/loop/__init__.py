"""Loop closure and relocalisation along a trajectory (docs/loop.md).

A trajectory (a ``semloc-sequence/1`` folder, or frames handed over live) is cut into
overlapping submaps (:mod:`.submaps`); each is built, fused and described
(:mod:`.build`), matched against the earlier submaps through :mod:`.recognise`, and an
accepted match becomes a loop constraint with an information matrix
(:mod:`.constraints`). :class:`LoopCloser` does this incrementally; :mod:`.posegraph`
optimises odometry plus loops with GTSAM (``semloc[loop]``), robust to wrong loops, and
reads and writes g2o files; :mod:`.evaluate` scores loops and trajectories against the
ground truth.
"""

from ..types import Frame
from .build import BuildConfig, BuiltSubmap, build_submap
from .closer import GateConfig, LoopCloser, LoopConfig, LoopConstraint, SubmapRecord
from .constraints import InformationConfig, alignment_information
from .posegraph import (
    Edge,
    GraphConfig,
    OdometryNoise,
    PoseGraph,
    odometry_graph,
    optimise,
    read_g2o,
    write_g2o,
)
from .recognise import LoopMatch, RecogniseConfig, SubmapStore, recognise
from .submaps import Submap, SubmapConfig, SubmapCutter, cut_submaps, queryable

__all__ = [
    "BuildConfig",
    "BuiltSubmap",
    "Edge",
    "Frame",
    "GateConfig",
    "GraphConfig",
    "InformationConfig",
    "LoopCloser",
    "LoopConfig",
    "LoopConstraint",
    "LoopMatch",
    "OdometryNoise",
    "PoseGraph",
    "RecogniseConfig",
    "Submap",
    "SubmapConfig",
    "SubmapCutter",
    "SubmapRecord",
    "SubmapStore",
    "alignment_information",
    "build_submap",
    "cut_submaps",
    "odometry_graph",
    "optimise",
    "queryable",
    "read_g2o",
    "recognise",
    "write_g2o",
]
