"""Frame-to-frame point-to-plane ICP (Open3D) tracking one object of a synthetic sequence: the paper's ICP baseline.

Usage: ``python bench/icp_object_baseline.py SEQ_DIR [--object 1] [--gaps 1 2 4]``

For each subsampling gap g, the object's masked depth of frame k-g is aligned to frame k with Open3D's
point-to-plane ICP (initialised with the previous relative motion), the relative motions are chained from the
ground-truth pose of the first frame, and the object ATE (RMSE of the object-origin positions against ground
truth) is printed. This checks that a sequence's motion is large enough for frame-to-frame ICP to drift (the
paper, Sec. IV-B: 0.047 / 0.070 / 0.807 m at gaps 1 / 2 / 4 on its sequences).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import torch

from objmap.cli import ArgumentParser, run_main
from objmap.data.tum import TUMSequence
from objmap.geometry.camera import backproject_depth, normals_from_depth


def object_cloud(frame, object_id: int) -> o3d.geometry.PointCloud:
    pts, valid = backproject_depth(frame.depth, frame.K.to(frame.depth.dtype))
    normals, nvalid = normals_from_depth(frame.depth, frame.K.to(frame.depth.dtype))
    keep = valid & nvalid & (frame.masks == object_id)
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(pts[keep].double().numpy())
    pc.normals = o3d.utility.Vector3dVector(normals[keep].double().numpy())
    return pc


def main() -> None:
    ap = ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seq")
    ap.add_argument("--object", type=int, default=1)
    ap.add_argument("--gaps", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--max-distance", type=float, default=0.05, help="ICP correspondence distance, metres")
    args = ap.parse_args()

    seq = TUMSequence(args.seq)
    obj = seq.objects[args.object]
    cams = seq.gt_poses.numpy()
    idx = [i for i in range(len(seq))]
    T_world_obj = np.stack([obj.pose_at(float(seq.timestamps[i])) for i in idx])
    clouds = [object_cloud(seq[i], args.object) for i in idx]
    reg = o3d.pipelines.registration
    print(f"{args.seq}: object {args.object}, {len(idx)} frames")
    print("| gap | frames | ICP object ATE (m) | mean GT step (m) |")
    print("|---|---:|---:|---:|")
    for g in args.gaps:
        frames = idx[::g]
        T_cam_obj = np.linalg.inv(cams[frames[0]]) @ T_world_obj[frames[0]]
        est, rel = [cams[frames[0]] @ T_cam_obj], np.eye(4)
        for a, b in zip(frames[:-1], frames[1:]):
            res = reg.registration_icp(
                clouds[a], clouds[b], args.max_distance, rel, reg.TransformationEstimationPointToPlane()
            )
            # maps the object's points in camera a to camera b: T_cam_obj(b) @ T_cam_obj(a)^-1
            rel = res.transformation
            T_cam_obj = rel @ T_cam_obj
            est.append(cams[b] @ T_cam_obj)
        est = np.stack(est)
        gt = T_world_obj[frames]
        ate = float(np.sqrt(np.mean(np.sum((est[:, :3, 3] - gt[:, :3, 3]) ** 2, -1))))
        step = float(np.mean(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=-1)))
        print(f"| {g} | {len(frames)} | {ate:.3f} | {step:.3f} |")


if __name__ == "__main__":
    torch.set_grad_enabled(False)
    sys.exit(run_main(Path(__file__).name, main))
