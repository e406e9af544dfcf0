r"""TUM RGB-D sequences: the reader, its association of rgb/depth/ground truth, and the trajectory format.

A sequence folder is laid out as the TUM RGB-D benchmark lays one out::

    rgb.txt, depth.txt          "timestamp filename" per line ("#" comments and blank lines skipped; any
                                order: frames are sorted by time; a repeated timestamp is an error)
    rgb/*.png                   8-bit colour
    depth/*.png                 16-bit depth, metres = value / depth_factor (default 5000), 0 = no measurement;
                                or 32-bit float depth in metres (PIL mode "F", e.g. a TIFF), NaN / inf = no
                                measurement (read as 0), negative values refused
    groundtruth.txt             optional, "timestamp tx ty tz qx qy qz qw" of T_world_camera
    camera.json                 optional, {"width", "height", "fx", "fy", "cx", "cy", "depth_factor"}

and, for the synthetic sequences of this project and for the output of a detector (the ``gt`` segmentation
backend reads ``masks/``)::

    masks/<depth file name>     instance image per frame, 8-bit (PIL mode L, or P: the palette index is the id)
                                or 16-bit, 0 = background, else the object id
    masks/<depth file stem>.json  optional, per frame: {"<id>": {"class": "chair", "score": 0.93}, ...} (score
                                in [0, 1], default 1); gives that frame's classes and scores and takes
                                precedence over instances.json
    masks/instances.json        {"<id>": "<class>"} (score 1); optional when every frame has its JSON
    objects/<id>/groundtruth.txt  TUM lines of T_world_object
    objects/<id>/meta.json      {"class": ..., "scale": s, "source": ..., "seed": ...}
    objects/<id>/mesh.ply       canonical mesh; a canonical point p lands in the world at T_world_object (s p)

Intrinsics come from, in this order: the ``intrinsics=`` argument, ``camera.json``, or the fr1/fr2/fr3 preset
named by the folder (``freiburg1``..``freiburg3`` or ``fr1``..``fr3`` in its name); with none of these the
reader refuses rather than guess. Everything that does not fit the layout raises :class:`DataError` naming the
file and what was expected: at open time for what the lists, the JSON files and the image headers tell (a
missing, empty, binary or malformed list, a folder where a file should be, an image of the wrong mode or size,
a truncated PNG, rgb and depth that cannot be associated), when a frame is read for its pixels.

Association follows TUM's ``associate.py``: candidate pairs with ``|a - (b + offset)| < max_difference``,
taken greedily by smallest difference, each stamp used at most once, returned sorted by the first stamp.

The package holds one concern a module: :mod:`~objmap.data.tum.sequence` (the reader :class:`TUMSequence`),
:mod:`~objmap.data.tum.textfiles` (trajectories and image lists), :mod:`~objmap.data.tum.association`,
:mod:`~objmap.data.tum.camera` (intrinsics, presets, ``camera.json``), :mod:`~objmap.data.tum.images`
(decoding colour, depth and masks), :mod:`~objmap.data.tum.masks` (``masks/``) and
:mod:`~objmap.data.tum.objects` (``objects/``); every public name is importable from here.
"""

from objmap.data.tum.association import associate
from objmap.data.tum.camera import (
    DEFAULT_DEPTH_FACTOR,
    PRESET_SIZE,
    TUM_PRESETS,
    CameraIntrinsics,
    infer_preset,
    read_camera_json,
    tum_intrinsics,
    write_camera_json,
)
from objmap.data.tum.objects import ObjectInfo
from objmap.data.tum.sequence import TUMSequence
from objmap.data.tum.textfiles import (
    matrix_to_quaternion,
    quaternion_to_matrix,
    read_image_list,
    read_tum_trajectory,
    write_tum_trajectory,
)

__all__ = [
    "DEFAULT_DEPTH_FACTOR",
    "PRESET_SIZE",
    "TUM_PRESETS",
    "CameraIntrinsics",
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
