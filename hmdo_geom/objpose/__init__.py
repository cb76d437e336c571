"""Object global pose (paper §4.2): hand-occluded silhouettes by ray casting and a genetic pose search.

- :mod:`~hmdo_geom.objpose.silhouette`: :class:`SilhouetteRenderer` (one BVH, a population per Embree call)
- :mod:`~hmdo_geom.objpose.ga`: roulette-wheel genetic search with uniform mutation (Eq. 5)
- :mod:`~hmdo_geom.objpose.refine`: Nelder–Mead refinement and CMA-ES alternatives
- :mod:`~hmdo_geom.objpose.estimate`: :func:`estimate_pose` for one frame
- :mod:`~hmdo_geom.objpose.track`: :func:`track_object` for a sequence (``SEQ/poses.json``)
- :mod:`~hmdo_geom.objpose.hull`: visual hulls from silhouettes (voxel carving + marching cubes)
"""

from hmdo_geom.objpose.estimate import (
    InitDistribution,
    Pose,
    PoseResult,
    PoseSearchOptions,
    SearchMethod,
    estimate_pose,
    pose_miou,
)
from hmdo_geom.objpose.silhouette import SilhouetteRenderer
from hmdo_geom.objpose.track import track_object

__all__ = ["InitDistribution", "Pose", "PoseResult", "PoseSearchOptions", "SearchMethod", "SilhouetteRenderer",
           "estimate_pose", "pose_miou", "track_object"]
