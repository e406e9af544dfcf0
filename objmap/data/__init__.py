"""Data: frames and sequence readers (TUM RGB-D layout, with the synthetic masks/ and objects/ extension)."""

from objmap.data.frame import DataError, Frame
from objmap.data.tum import (
    DEFAULT_DEPTH_FACTOR,
    TUM_PRESETS,
    CameraIntrinsics,
    ObjectInfo,
    TUMSequence,
    associate,
    infer_preset,
    matrix_to_quaternion,
    quaternion_to_matrix,
    read_camera_json,
    read_image_list,
    read_tum_trajectory,
    tum_intrinsics,
    write_camera_json,
    write_tum_trajectory,
)

__all__ = [
    "DEFAULT_DEPTH_FACTOR",
    "TUM_PRESETS",
    "CameraIntrinsics",
    "DataError",
    "Frame",
    "ObjectInfo",
    "TUMSequence",
    "associate",
    "infer_preset",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "read_camera_json",
    "read_image_list",
    "read_tum_trajectory",
    "tum_intrinsics",
    "write_camera_json",
    "write_tum_trajectory",
]
