"""Camera geometry for the front end: intrinsics, rotations, poses, projection and warping.

Conventions (shared with the rest of scslam):

- ``T_a_b`` is a 4x4 matrix that maps points from frame ``b`` into frame ``a``.
- Pixel coordinates follow OpenCV: pixel ``(u, v)`` is column ``u``, row ``v``, and the centre of
  the top-left pixel is ``(0, 0)``.
- Intrinsics ``K`` are 3x3 ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``.
- Batched torch functions take and return ``(B, ...)`` tensors; device and dtype follow the inputs.

The intrinsics helpers accept a numpy array (and return a float64 copy) or a torch tensor of shape
``(..., 3, 3)`` (and return a new tensor of the same dtype and device).

Modules: :mod:`~frontend.geometry.intrinsics` (scale, resize, crop, flip ``K``),
:mod:`~frontend.geometry.poses` (Euler angles, pose vectors, axis-angle, rigid transforms),
:mod:`~frontend.geometry.projection` (pixel grids, back-projection, projection),
:mod:`~frontend.geometry.warp` (inverse warping) and :mod:`~frontend.geometry.checks` (shape
checks). Every public name is importable from ``frontend.geometry``.
"""

from frontend.geometry.intrinsics import (
    ArrayOrTensor,
    ScalarOrTensor,
    crop_intrinsics,
    flip_intrinsics,
    resize_intrinsics,
    scale_intrinsics,
)
from frontend.geometry.poses import (
    axis_angle_to_matrix,
    euler2mat,
    invert_transform,
    mat2euler,
    mat2pose_vec,
    matrix_to_axis_angle,
    pose_vec2mat,
)
from frontend.geometry.projection import (
    backproject,
    pixel_grid,
    project,
    transform_points,
)
from frontend.geometry.warp import GRID_CONVENTIONS, WarpResult, inverse_warp

__all__ = [
    "GRID_CONVENTIONS",
    "ArrayOrTensor",
    "ScalarOrTensor",
    "WarpResult",
    "axis_angle_to_matrix",
    "backproject",
    "crop_intrinsics",
    "euler2mat",
    "flip_intrinsics",
    "inverse_warp",
    "invert_transform",
    "mat2euler",
    "mat2pose_vec",
    "matrix_to_axis_angle",
    "pixel_grid",
    "pose_vec2mat",
    "project",
    "resize_intrinsics",
    "scale_intrinsics",
    "transform_points",
]
