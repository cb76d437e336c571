"""The open articulated hand model: skeleton, generated surface, bone-heat skinning, FK, LBS (Eq. 4).

``HandModel.build("right")`` generates the model; ``hmdo_geom.hand.mano.load_mano(path)`` loads a
user's MANO file into the same API. Reconstruction stages (fitting, tracking) build on :class:`HandModel`.
"""

from hmdo_geom.hand.model import FKResult, HandModel, anatomical_to_free, mirror_pose
from hmdo_geom.hand.skeleton import PoseMode, Skeleton, make_skeleton

__all__ = ["FKResult", "HandModel", "PoseMode", "Skeleton", "anatomical_to_free", "make_skeleton", "mirror_pose"]
