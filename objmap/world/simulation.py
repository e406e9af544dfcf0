r"""Simulating a synthetic sequence: the room, the chairs and furniture laid out in it, their motion, the
person, the camera and the lights, as poses in the room frame for every frame (:func:`simulate`, deterministic
in ``cfg.seed``). :func:`objmap.world.sequence.write_sequence` renders and writes them.

Motion (all in frames, see :func:`chair_trajectories`): a moving chair translates in the floor plane by a sum
of three sinusoids per axis (lateral : depth amplitude 1 : 0.5, periods around
:math:`2\pi\,\text{extent} / (\tfrac{\pi}{2}\,\text{speed})`) and turns about the vertical by a drift plus
three sinusoids; both are rescaled so that the **mean** step over the sequence is exactly
``trans_per_frame`` metres and ``rot_per_frame`` degrees. An optional tilt (``tilt_deg``, sinusoidal about
the two horizontal axes) lifts the chair so its lowest vertex stays on the floor.

Layout (in the floor plane, "depth" = away from the camera's initial position, "lateral" = across its view):
static chairs stand in a row through the scene centre (``chair_spacing`` apart); with ``occlusions=True`` the
moving chairs move in lanes 0.55 m (and 1.3 m for a second one) in front of that row, sweeping across it, and
the person walks across 1.1 m in front of the scene centre, so both pass in front of the static chairs; with
``occlusions=False`` all chairs share the row with slots far enough apart for the lateral sweeps not to meet,
and the person walks 1.2 m behind the row. (A second moving chair's lane crosses the person's path: nothing
stops the two from interpenetrating.)

Camera (``camera_motion``): ``static``; ``orbit`` (the azimuth turns by ``orbit_deg_per_frame`` around the scene
centre, looking at it); ``handheld`` (the static pose times a smooth random jitter of
``jitter_m`` / ``jitter_deg`` amplitude); ``sphere`` (``frames`` views spread uniformly, by a Fibonacci
lattice, over the spherical cap ``sphere_elevation_deg`` around the first chair, looking at its centre).
``orbit`` gets the same jitter on top (set ``jitter_m=0 jitter_deg=0`` for a smooth orbit); ``pan`` (the static
pose turned to look at a point swinging sideways by ``pan_m`` with period ``pan_period`` frames, jitter on top).

Table layout (``layout="table"``, the ``cluttered`` preset): a table (1.3-1.6 x 0.75-0.9 m, 0.74 m high, four
legs; :mod:`objmap.world.furniture`) at the scene centre, its length across the camera's view. Static chairs
take slots around it — two on the far side (the table hides their seats and legs), two on the near side, one
at each end — facing it (yaw +-10 degrees), their nearest point 3-12 cm from its edge. A moving chair (at most
one) is *pulled out* from a near slot and pushed back: the floor motion's larger component moves it away from
the table (never nearer than its horizontal radius + 5 cm), the smaller one sideways, and the other near slot
stays free. ``n_clutter`` textured boxes: half on the table top, half on the floor 2-2.5 m from the centre,
clear of each other, of the camera's side and of the person's path, which runs behind the far chairs. The camera
looks at the table's near edge. Chairs are procedural, or ``real_ratio`` of them real models from
``chair_models`` (:class:`~objmap.data.mesh_folders.MeshFolder`: canonical, repaired; ``source`` in
``meta.json`` names the file, ``seed`` is null). Table and boxes are instances of classes ``table`` and ``box``
(``instances.json``, ``objects/<id>/`` with ``source: "furniture"``, scale 1, a constant pose); their ids follow
the chairs' and the person's. The table layout and the real models draw from their own random generator, so
the row layout's sequences are unchanged by these knobs. Nothing interpenetrates (tested by separating axes on
the floor footprints, every frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
import trimesh
from scipy.spatial.transform import Rotation

from objmap.geometry.camera import look_at
from objmap.world.furniture import Furniture, make_box, make_table
from objmap.world.human import HumanWalker
from objmap.world.lights import random_lights
from objmap.world.room import Room
from objmap.world.sequence_config import TABLE_SLOTS, SequenceConfig
from objmap.world.shapes.chairs import chair_split, make_chair

__all__ = ["ChairSpec", "FurnitureSpec", "SimulatedSequence", "simulate", "chair_trajectories", "mesh_centre"]

_LOOK_HEIGHT = 0.45  # metres: the camera looks at this height above the scene centre (a chair's middle)


@dataclass
class ChairSpec:
    """One chair of a simulated sequence: its id, seed, scale, canonical mesh and per-frame room poses."""

    instance_id: int
    seed: int | None  # None for a real model
    scale: float
    mesh: trimesh.Trimesh
    face_part: np.ndarray
    T_room_object: np.ndarray  # (N, 4, 4)
    moving: bool
    source: str = "procedural_chair"  # or the real model's file, "<folder>/<key>"


@dataclass
class FurnitureSpec:
    """A static piece of furniture of a simulated sequence: its id, :class:`~objmap.world.furniture.Furniture`
    and room pose."""

    instance_id: int
    item: Furniture
    T_room_object: np.ndarray  # (4, 4)


@dataclass
class SimulatedSequence:
    """Everything :func:`~objmap.world.sequence.write_sequence` renders: poses in the room frame, lights, the
    person."""

    config: SequenceConfig
    K: np.ndarray
    timestamps: np.ndarray  # (N,)
    T_room_camera: np.ndarray  # (N, 4, 4)
    chairs: list[ChairSpec]
    human: HumanWalker | None
    human_id: int | None
    lights: list
    room: Room
    furniture: list = field(default_factory=list)

    @property
    def T_world_room(self) -> np.ndarray:
        """The rigid transform from the room frame to the written world frame :math:`(4, 4)`."""
        if self.config.world == "room":
            return np.eye(4)
        return _inv(self.T_room_camera[0])


def _inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _rot_y(theta: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    R = np.zeros(np.shape(theta) + (3, 3))
    R[..., 0, 0], R[..., 0, 2], R[..., 1, 1], R[..., 2, 0], R[..., 2, 2] = c, s, 1.0, -s, c
    return R


def _sinusoids(rng: np.random.Generator, t: np.ndarray, omega: float, n: int = 3) -> np.ndarray:
    """A smooth random curve :math:`\\sum_k a_k \\sin(\\omega_k t + \\phi_k)` with zero value at ``t = 0``,
    ``omega_k = omega * U(0.6, 1.4)``, ``a_k = U(0.5, 1) / n``."""
    w = omega * rng.uniform(0.6, 1.4, n)
    a = rng.uniform(0.5, 1.0, n) / n
    ph = rng.uniform(0.0, 2 * math.pi, n)
    f = (a[:, None] * np.sin(w[:, None] * t[None] + ph[:, None])).sum(0)
    return f - f[0]


def _mean_step(x: np.ndarray) -> float:
    """Mean norm of the frame-to-frame differences of ``x`` :math:`(N, D)`, 0 for a single frame."""
    return float(np.linalg.norm(np.diff(x, axis=0), axis=1).mean()) if len(x) > 1 else 0.0


def chair_trajectories(
    rng: np.random.Generator, n_frames: int, trans_per_frame: float, rot_per_frame_deg: float, extent: float
) -> tuple[np.ndarray, np.ndarray]:
    """Smooth random floor motion: offsets :math:`(N, 2)` (lateral, depth) metres and yaw :math:`(N,)` radians,
    both zero at frame 0, rescaled so that the mean step is exactly ``trans_per_frame`` and
    ``rot_per_frame_deg`` (for ``n_frames >= 2``)."""
    t = np.arange(n_frames, dtype=np.float64)
    omega = max(0.5 * math.pi * trans_per_frame / max(extent, 1e-6), 1e-3)  # rad per frame
    offsets = np.stack([_sinusoids(rng, t, omega), 0.5 * _sinusoids(rng, t, omega)], -1)
    m = _mean_step(offsets)
    offsets = offsets * (trans_per_frame / m) if m > 0 else offsets * 0.0
    drift = rng.choice([-1.0, 1.0])
    yaw = drift * t + 0.7 * 20.0 * _sinusoids(rng, t, 2 * math.pi / 80.0)  # wobble ~0.7 of the drift rate
    m = _mean_step(yaw[:, None])
    yaw = yaw * (math.radians(rot_per_frame_deg) / m) if m > 0 else yaw * 0.0
    return offsets, yaw


def _jitter(rng: np.random.Generator, t: np.ndarray, amp_m: float, amp_deg: float) -> np.ndarray:
    """Smooth hand-held jitter :math:`(N, 4, 4)` (camera-frame perturbation), identity-valued at frame 0."""
    omega = 2 * math.pi / 25.0  # about a 0.8 s shake at 30 Hz
    trans = np.stack([amp_m * _sinusoids(rng, t, omega) for _ in range(3)], -1)
    rotvec = np.stack([math.radians(amp_deg) * _sinusoids(rng, t, omega) for _ in range(3)], -1)
    J = np.tile(np.eye(4), (len(t), 1, 1))
    J[:, :3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    J[:, :3, 3] = trans
    return J


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    return look_at(torch.as_tensor(eye, dtype=torch.float64), torch.as_tensor(target, dtype=torch.float64), up).numpy()


def _fibonacci_cap(n: int, el_lo: float, el_hi: float, phase: float) -> tuple[np.ndarray, np.ndarray]:
    """``n`` (azimuth, elevation) radians spread uniformly in area over the cap between two elevations."""
    i = np.arange(n, dtype=np.float64) + 0.5
    s_lo, s_hi = math.sin(math.radians(el_lo)), math.sin(math.radians(el_hi))
    el = np.arcsin(s_lo + (s_hi - s_lo) * i / n)  # uniform in sin(elevation) = uniform in area
    az = phase + i * math.pi * (3.0 - math.sqrt(5.0))  # golden angle
    return az, el


def _table(rng: np.random.Generator) -> Furniture:
    """The table of layout=table: 1.3-1.6 m long, 0.75-0.9 m wide, 0.74 m high."""
    return make_table(length=float(rng.uniform(1.3, 1.6)), width=float(rng.uniform(0.75, 0.9)))


def _real_chairs(cfg: SequenceConfig, rng: np.random.Generator) -> dict:
    """``{chair index: (MeshShape, source)}`` of the chairs that are real models (``real_ratio`` of them)."""
    n_real = int(round(cfg.real_ratio * cfg.n_chairs))
    if n_real == 0:
        return {}
    from objmap.data.mesh_folders import MeshFolder

    folder = MeshFolder(cfg.chair_models)
    if len(folder) < n_real:
        raise ValueError(f"chair_models={cfg.chair_models!r}: {len(folder)} model(s), {n_real} real chairs wanted")
    which = rng.choice(cfg.n_chairs, n_real, replace=False)
    picks = rng.choice(len(folder), n_real, replace=False)
    return {int(k): (folder[int(i)], f"{cfg.chair_models}/{folder.models[int(i)].key}") for k, i in zip(which, picks)}


def _horizontal_radius(verts: np.ndarray) -> float:
    return float(np.sqrt(verts[:, 0] ** 2 + verts[:, 2] ** 2).max())


def _pulled_out(offsets: np.ndarray, slot, table: Furniture, verts: np.ndarray):
    """The moving chair of layout=table, pulled out from its near slot and pushed back: the floor motion's
    larger (lateral) component becomes the motion away from the table, the smaller one sideways, and the
    chair's centre stays at least its horizontal radius + 0.05 m in front of the table's near edge, whatever its
    yaw (it touches that clearance at its closest). Returns the offsets (lateral, depth) and the base position."""
    swapped = offsets[:, ::-1].copy()
    clear = 0.5 * table.extents[2] + 0.05 + _horizontal_radius(verts)
    swapped[:, 1] -= swapped[:, 1].max()  # <= 0: never nearer the table than at its closest
    return swapped, (slot[1] * table.extents[0], -clear)


def _table_place(slot, table: Furniture, verts: np.ndarray, az0: float, lateral: np.ndarray, depth: np.ndarray, rng):
    """A static chair's ``(lateral, depth)`` position and yaw at a table slot: facing the table (yaw +-10
    degrees), its nearest point 0.03-0.12 m from the table's edge, so it never reaches under the top."""
    side, along = slot
    L, W = table.extents[0], table.extents[2]
    outward = {"far": (0.0, 1.0), "near": (0.0, -1.0), "left": (-1.0, 0.0), "right": (1.0, 0.0)}[side]
    edge = 0.5 * (W if side in ("far", "near") else L)
    facing_yaw = {"far": az0, "near": az0 + math.pi, "left": az0 - math.pi / 2, "right": az0 + math.pi / 2}[side]
    yaw = facing_yaw + math.radians(rng.uniform(-10.0, 10.0))
    f = -(outward[0] * lateral + outward[1] * depth)  # toward the table, world
    reach = float((verts @ _rot_y(np.array(yaw)).T @ f).max())
    d = edge + rng.uniform(0.03, 0.12) + reach
    lat = outward[0] * d + (along * L if side in ("far", "near") else 0.0)
    return (lat, outward[1] * d), yaw


def _clutter(rng: np.random.Generator, table: Furniture, n: int) -> list:
    """``n`` textured boxes with their ``(lateral, depth, height, yaw)``: half (rounded up) on the table top,
    the rest on the floor 2.0-2.5 m from the centre, away from the camera's side and the person's path; a box
    that finds no free place in 50 tries is left out."""
    L, H, W = table.extents
    person = 0.5 * W + 1.1
    out, placed = [], []  # placed: (lateral, depth, radius, on_top)
    for j in range(n):
        top = j < (n + 1) // 2
        size = (
            rng.uniform([0.08, 0.05, 0.08], [0.3, 0.3, 0.3]) if top else rng.uniform([0.25, 0.2, 0.25], [0.6, 0.7, 0.6])
        )
        r = 0.5 * math.hypot(size[0], size[2])
        for _ in range(50):
            if top:
                lat, dep = rng.uniform(-0.5 * L + r, 0.5 * L - r), rng.uniform(-0.5 * W + r, 0.5 * W - r)
            else:
                rad, phi = rng.uniform(2.0, 2.5), math.radians(rng.uniform(-100.0, 100.0))
                lat, dep = rad * math.sin(phi), rad * math.cos(phi)
                if abs(dep - person) < 0.35 + r and abs(lat) < 1.75 + r:
                    continue
            if all(math.hypot(lat - a, dep - b) > r + c for a, b, c, t in placed if t == top):
                placed.append((lat, dep, r, top))
                out.append((make_box(size), (lat, dep, H if top else 0.0, rng.uniform(0.0, math.pi))))
                break
    return out


def simulate(cfg: SequenceConfig) -> SimulatedSequence:
    """All poses of a sequence (room frame), its chairs, person and lights; deterministic in ``cfg.seed``."""
    cfg.validate()
    n = int(cfg.frames)
    rng = np.random.default_rng([int(cfg.seed), 20240])
    room = Room()
    t_frames = np.arange(n, dtype=np.float64)
    timestamps = np.array([float(f"{i / cfg.fps:.6f}") for i in range(n)])

    # camera base viewpoint
    az0 = math.radians(cfg.azimuth_deg) if cfg.azimuth_deg is not None else rng.uniform(0, 2 * math.pi)
    cam_h = rng.uniform(*cfg.camera_height_range)
    toward_cam = np.array([math.sin(az0), 0.0, math.cos(az0)])  # from the scene centre to the camera
    depth_axis = -toward_cam  # away from the camera
    lateral_axis = np.cross(np.array([0.0, 1.0, 0.0]), depth_axis)

    # chairs
    if cfg.chair_seeds is not None:
        seeds = [int(s) for s in cfg.chair_seeds]
    else:
        seeds = [int(s) for s in rng.choice(chair_split(cfg.chair_split), cfg.n_chairs, replace=False)]
    n_static = cfg.n_chairs - cfg.n_moving
    # the table layout and the real models draw from their own generator, so the row layout's draws (and the
    # sequences of its presets) are what they were before these existed
    extra = np.random.default_rng([int(cfg.seed), 20241])
    table = _table(extra) if cfg.layout == "table" else None
    real = _real_chairs(cfg, extra)
    if table is not None:
        # a moving chair is pulled out from a near slot and pushed back; the other near slot stays free
        moving_slot = TABLE_SLOTS[2 + int(extra.integers(2))]
        free = [t for t in TABLE_SLOTS if t[0] != "near"] if cfg.n_moving else list(TABLE_SLOTS)
        slots = [moving_slot] * cfg.n_moving + [free[i] for i in extra.permutation(len(free))[:n_static]]
    elif cfg.occlusions:
        # static chairs in a row through the centre; moving ones in lanes in front of it (or at the centre alone)
        row = (np.arange(n_static) - (n_static - 1) / 2) * cfg.chair_spacing
        lanes = [-0.55, -1.3] if n_static else [0.0, -0.9]
        slots = [(0.0, lanes[k]) for k in range(cfg.n_moving)] + [(float(x), 0.0) for x in row]
    else:
        spacing = max(cfg.chair_spacing, 2 * cfg.motion_extent + 0.9) if cfg.n_moving else cfg.chair_spacing
        row = (np.arange(cfg.n_chairs) - (cfg.n_chairs - 1) / 2) * spacing
        slots = [(float(x), 0.0) for x in row]
    chairs: list[ChairSpec] = []
    for k, seed in enumerate(seeds):
        if k in real:
            shape, source = real[k]
            verts = np.asarray(shape.mesh.vertices, np.float32).astype(np.float64)
            mesh = trimesh.Trimesh(verts, np.asarray(shape.mesh.faces, np.int64), process=False)
            face_part = np.zeros(len(mesh.faces), np.int64)
        else:
            chair = make_chair(seed, voxel=cfg.chair_voxel)
            verts = np.asarray(chair.mesh.vertices, np.float32).astype(np.float64)  # as PLY stores them
            mesh = trimesh.Trimesh(verts, np.asarray(chair.mesh.faces, np.int64), process=False)
            face_part, source = np.asarray(chair.face_part, np.int64), "procedural_chair"
        s = float(rng.uniform(*cfg.scale_range))
        moving = k < cfg.n_moving
        yaw0 = az0 + math.radians(rng.uniform(-60.0, 60.0))  # roughly facing the camera
        if table is not None and not moving:
            (lat, dep), yaw0 = _table_place(slots[k], table, s * verts, az0, lateral_axis, depth_axis, extra)
        elif table is None:
            lat, dep = slots[k]
        if moving:
            offsets, yaw = chair_trajectories(rng, n, cfg.trans_per_frame, cfg.rot_per_frame, cfg.motion_extent)
            if table is not None:
                offsets, (lat, dep) = _pulled_out(offsets, slots[k], table, s * verts)
            tilt = np.stack(
                [math.radians(cfg.tilt_deg) * _sinusoids(rng, t_frames, 2 * math.pi / 60) for _ in "xz"], -1
            )
        else:
            offsets, yaw, tilt = np.zeros((n, 2)), np.zeros(n), np.zeros((n, 2))
        R = _rot_y(yaw0 + yaw)
        if cfg.tilt_deg > 0:
            R_tilt = Rotation.from_rotvec(np.stack([tilt[:, 0], np.zeros(n), tilt[:, 1]], -1)).as_matrix()
            R = R_tilt @ R
        T = np.tile(np.eye(4), (n, 1, 1))
        T[:, :3, :3] = R
        centre = (lat + offsets[:, 0])[:, None] * lateral_axis + (dep + offsets[:, 1])[:, None] * depth_axis
        # lowest world y of the rotated mesh (frame by frame: an (N, V) product would not fit in memory)
        lowest = np.array([(s * verts @ R[i, 1, :]).min() for i in range(n)])
        T[:, :3, 3] = centre + (-lowest)[:, None] * np.array([0.0, 1.0, 0.0])
        chairs.append(ChairSpec(k + 1, None if k in real else seed, s, mesh, face_part, T, moving, source))

    # furniture: the table, the clutter (ids after the chairs and the person)
    furniture: list[FurnitureSpec] = []
    if table is not None:
        next_id = cfg.n_chairs + (2 if cfg.human else 1)
        frame = np.eye(4)
        frame[:3, 0], frame[:3, 1], frame[:3, 2] = lateral_axis, (0.0, 1.0, 0.0), depth_axis
        furniture.append(FurnitureSpec(next_id, table, frame))
        for j, (box, (bl, bd, by, byaw)) in enumerate(_clutter(extra, table, cfg.n_clutter)):
            T_box = frame.copy()
            T_box[:3, :3] = frame[:3, :3] @ _rot_y(byaw)
            T_box[:3, 3] = bl * lateral_axis + bd * depth_axis + np.array([0.0, by, 0.0])
            furniture.append(FurnitureSpec(next_id + 1 + j, box, T_box))

    # camera poses
    if cfg.camera_motion == "sphere":
        c = chairs[0].T_room_object[0]
        target = c[:3, 3] + c[:3, :3] @ (chairs[0].scale * mesh_centre(chairs[0].mesh))
        az, el = _fibonacci_cap(n, *cfg.sphere_elevation_deg, phase=az0)
        dirs = np.stack([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], -1)
        T_cam = np.stack([_look_at(target + cfg.camera_distance * d, target) for d in dirs])
    else:
        rate = math.radians(cfg.orbit_deg_per_frame) if cfg.camera_motion == "orbit" else 0.0
        az = az0 + rate * (t_frames - 0.5 * (n - 1))
        centre = np.array([0.0, _LOOK_HEIGHT, 0.0])
        if table is not None:  # look at the table's near edge: the chair pulled out from it is in view
            centre = centre - 0.5 * table.extents[2] * depth_axis
        swing = np.sin(2 * math.pi * t_frames / cfg.pan_period) if cfg.camera_motion == "pan" else np.zeros(n)
        T_cam = np.stack(
            [
                _look_at(
                    np.array([cfg.camera_distance * math.sin(a), cam_h, cfg.camera_distance * math.cos(a)]),
                    centre + cfg.pan_m * w * lateral_axis,
                )
                for a, w in zip(az, swing)
            ]
        )
        if cfg.camera_motion in ("handheld", "orbit", "pan") and (cfg.jitter_m > 0 or cfg.jitter_deg > 0):
            T_cam = T_cam @ _jitter(rng, t_frames, cfg.jitter_m, cfg.jitter_deg)

    # the person
    human, human_id = None, None
    if cfg.human:
        lane = -1.1 if cfg.occlusions else 1.2
        if table is not None:  # behind the far chairs: hidden by them and the table, and hiding the wall
            lane = 0.5 * table.extents[2] + 1.1
        half = 1.4
        start = lane * depth_axis - half * lateral_axis
        end = lane * depth_axis + half * lateral_axis
        if rng.random() < 0.5:
            start, end = end, start
        human = HumanWalker(start, end, speed=cfg.human_speed, height=cfg.human_height, loop=True)
        human_id = cfg.n_chairs + 1

    lights = random_lights(rng, cfg.n_lights, room) if cfg.n_lights > 0 else []
    return SimulatedSequence(cfg, cfg.intrinsics(), timestamps, T_cam, chairs, human, human_id, lights, room, furniture)


def mesh_centre(mesh: trimesh.Trimesh) -> np.ndarray:
    """Centre of a mesh's axis-aligned bounding box :math:`(3,)`."""
    lo, hi = mesh.bounds
    return 0.5 * (lo + hi)
