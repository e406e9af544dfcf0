"""Metrics shared by the evaluation, the training modules and the mapper: surfaces, occupancies, trajectories.

- :mod:`objmap.metrics.surface`: Chamfer-L1, volumetric IoU, the raw TSDF's occupancy.
- :mod:`objmap.metrics.trajectory`: ATE, RPE and the paper's object tracking metrics.

Imports nothing of the evaluation, the pipeline or the training (only geometry and the TSDF sampler): the
evaluation is a leaf that everything else does without.
"""

from objmap.metrics.surface import KDTREE, chamfer_l1, chamfer_to_reference, occupancy_iou, tsdf_occupancy
from objmap.metrics.trajectory import align_first, as_trajectory, ate, object_metrics, rotation_angle_deg, rpe

__all__ = [
    "KDTREE",
    "align_first",
    "as_trajectory",
    "ate",
    "chamfer_l1",
    "chamfer_to_reference",
    "object_metrics",
    "occupancy_iou",
    "rotation_angle_deg",
    "rpe",
    "tsdf_occupancy",
]
