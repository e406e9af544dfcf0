r"""An articulated capsule person with a walking gait, and a walker that moves it through a room.

The person frame is y up, facing +z, x to the person's left (right-handed), feet on ``y = 0``. The body is
ten capsules (torso, head, upper/lower arm and leg on each side) with proportions of a standing adult as
fractions of the height :math:`H` (Drillis and Contini's segment table: hip 0.53 H, knee 0.285 H, shoulder
0.82 H, thigh 0.245 H, shank 0.246 H, upper arm 0.186 H, forearm + hand 0.2 H).

The gait is a function of the phase :math:`\phi` (cycles; 1 = one stride, two steps), :math:`w = 2\pi\phi`:

* hip flexion: left :math:`25^\circ \sin w`, right :math:`-25^\circ \sin w`;
* knee flexion: left :math:`5^\circ + 50^\circ (1 + \cos w)/2`, right :math:`5^\circ + 50^\circ (1 - \cos w)/2`
  (largest in mid-swing, when that hip swings forward through zero);
* shoulder flexion opposite to the hip of the same side, :math:`\mp 20^\circ \sin w`;
* elbow flexion :math:`10^\circ + 20^\circ (1 \mp \sin w)/2`, larger while the arm swings forward.

After posing, the body is lifted so that its lowest point is on ``y = 0`` (the stance foot on the floor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

from objmap.world.arrays import _vec3
from objmap.world.render import SceneObject

__all__ = ["HUMAN_PARTS", "HUMAN_PART_COLORS", "gait_angles", "human_mesh", "HumanWalker"]

HUMAN_PARTS = (
    "torso",
    "head",
    "upper_arm_left",
    "lower_arm_left",
    "upper_arm_right",
    "lower_arm_right",
    "upper_leg_left",
    "lower_leg_left",
    "upper_leg_right",
    "lower_leg_right",
)

_SKIN, _SHIRT, _TROUSERS = (0.85, 0.64, 0.52), (0.20, 0.36, 0.62), (0.22, 0.22, 0.28)
HUMAN_PART_COLORS = np.array(
    [_SHIRT, _SKIN, _SHIRT, _SKIN, _SHIRT, _SKIN, _TROUSERS, _TROUSERS, _TROUSERS, _TROUSERS], dtype=np.float64
)


def _capsule(a: np.ndarray, b: np.ndarray, radius: float, segments: int) -> trimesh.Trimesh:
    """A capsule whose axis runs from ``a`` to ``b`` (the centres of its end spheres)."""
    axis = b - a
    length = float(np.linalg.norm(axis))
    cap = trimesh.creation.capsule(height=max(length, 1e-6), radius=radius, count=[segments, segments])
    T = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], axis / max(length, 1e-12))
    T[:3, 3] = 0.5 * (a + b)
    cap.apply_transform(T)
    return cap


def _limb_dir(angle: float) -> np.ndarray:
    """Unit vector hanging down (-y) rotated forward (+z) by ``angle`` radians about x."""
    return np.array([0.0, -math.cos(angle), math.sin(angle)])


def gait_angles(phase: float) -> dict[str, float]:
    """Joint angles in radians at gait ``phase`` (cycles); flexion positive (limb forward / knee bent)."""
    w = 2 * math.pi * phase
    d = math.radians
    return {
        "hip_left": d(25) * math.sin(w),
        "hip_right": -d(25) * math.sin(w),
        "knee_left": d(5) + d(50) * 0.5 * (1 + math.cos(w)),
        "knee_right": d(5) + d(50) * 0.5 * (1 - math.cos(w)),
        "shoulder_left": -d(20) * math.sin(w),
        "shoulder_right": d(20) * math.sin(w),
        "elbow_left": d(10) + d(20) * 0.5 * (1 - math.sin(w)),
        "elbow_right": d(10) + d(20) * 0.5 * (1 + math.sin(w)),
    }


def human_mesh(phase: float, height: float = 1.75, segments: int = 16) -> tuple[trimesh.Trimesh, np.ndarray]:
    """The capsule person at gait ``phase``, in the person frame (y up, facing +z, feet on y = 0).

    Args:
        phase: gait phase in cycles (only its fractional part matters).
        height: standing height in metres (top of the head when upright).
        segments: resolution of each capsule (``trimesh.creation.capsule`` count); 16 gives about 5k faces.

    Returns:
        The mesh (a union of ten closed capsules, not merged) and ``face_part`` :math:`(F,)` int64, the index
        into :data:`HUMAN_PARTS` of each face.
    """
    if not (math.isfinite(height) and height > 0):
        raise ValueError(f"height: expected a positive height in metres, got {height!r}")
    H = float(height)
    a = gait_angles(float(phase))
    r_torso, r_head = 0.085 * H, 0.058 * H
    r_uarm, r_larm, r_thigh, r_shank = 0.026 * H, 0.022 * H, 0.036 * H, 0.028 * H
    hip_y, shoulder_y = 0.53 * H, 0.82 * H
    hip_x, shoulder_x = 0.055 * H, r_torso + r_uarm + 0.005 * H
    thigh, shank, uarm, larm = 0.245 * H, 0.246 * H, 0.186 * H, 0.2 * H

    parts: list[tuple[np.ndarray, np.ndarray, float]] = [
        (np.array([0.0, 0.56 * H, 0.0]), np.array([0.0, 0.78 * H, 0.0]), r_torso),  # torso
        (np.array([0.0, 0.935 * H, 0.0]), np.array([0.0, 0.945 * H, 0.0]), r_head),  # head
    ]
    for side, sx in (("left", 1.0), ("right", -1.0)):
        sh = np.array([sx * shoulder_x, shoulder_y, 0.0])
        elbow = sh + uarm * _limb_dir(a[f"shoulder_{side}"])
        wrist = elbow + larm * _limb_dir(a[f"shoulder_{side}"] + a[f"elbow_{side}"])
        parts += [(sh, elbow, r_uarm), (elbow, wrist, r_larm)]
    for side, sx in (("left", 1.0), ("right", -1.0)):
        hip = np.array([sx * hip_x, hip_y, 0.0])
        knee = hip + thigh * _limb_dir(a[f"hip_{side}"])
        ankle = knee + shank * _limb_dir(a[f"hip_{side}"] - a[f"knee_{side}"])
        parts += [(hip, knee, r_thigh), (knee, ankle, r_shank)]

    meshes = [_capsule(p, q, r, segments) for p, q, r in parts]
    face_part = np.concatenate([np.full(len(m.faces), i, np.int64) for i, m in enumerate(meshes)])
    mesh = trimesh.util.concatenate(meshes)
    mesh.apply_translation([0.0, -mesh.vertices[:, 1].min(), 0.0])
    return mesh, face_part


@dataclass
class HumanWalker:
    """A person walking on the floor from ``start`` to ``end`` (and back, with ``loop``), facing where it goes.

    The world is y-up: the person stands on ``y = start[1]``, its +z axis along the horizontal walking
    direction. It starts at ``t0``; before that it stands at ``start``. Without ``loop`` it stops at ``end``
    (and the gait phase stops with it).

    Attributes:
        start, end: :math:`(3,)` world points on the floor, apart in x-z.
        speed: walking speed in m/s.
        height: the person's height in metres.
        stride_length: distance of one gait cycle (two steps); ``None`` = ``0.8 * height``.
        loop: walk back and forth forever.
        t0: start time in seconds.
        phase0: gait phase at ``t0``.
    """

    start: np.ndarray
    end: np.ndarray
    speed: float = 1.2
    height: float = 1.75
    stride_length: float | None = None
    loop: bool = True
    t0: float = 0.0
    phase0: float = 0.0

    def __post_init__(self):
        self.start, self.end = _vec3(self.start, "start"), _vec3(self.end, "end")
        delta = self.end - self.start
        delta[1] = 0.0
        self._length = float(np.linalg.norm(delta))
        if self._length < 1e-6:
            raise ValueError("end: expected a point apart from start in the x-z plane")
        self._dir = delta / self._length
        if not self.speed > 0:
            raise ValueError(f"speed: expected a positive speed in m/s, got {self.speed!r}")
        if self.stride_length is None:
            self.stride_length = 0.8 * self.height
        if not self.stride_length > 0:
            raise ValueError(f"stride_length: expected a positive length, got {self.stride_length!r}")

    def distance(self, t: float) -> float:
        """Distance walked by time ``t``."""
        d = self.speed * max(0.0, float(t) - self.t0)
        return d if self.loop else min(d, self._length)

    def _place(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        d = self.distance(t)
        m = d % (2 * self._length) if self.loop else d
        if m <= self._length:
            pos, heading = self.start + m * self._dir, self._dir
        else:
            pos, heading = self.start + (2 * self._length - m) * self._dir, -self._dir
        pos = pos.copy()
        pos[1] = self.start[1]
        return pos, heading

    def phase(self, t: float) -> float:
        """Gait phase in ``[0, 1)`` at time ``t``."""
        return (self.phase0 + self.distance(t) / self.stride_length) % 1.0

    def T_world_person(self, t: float) -> np.ndarray:
        """Rigid :math:`(4, 4)` person-to-world pose at time ``t`` (float64)."""
        pos, z = self._place(t)
        y = np.array([0.0, 1.0, 0.0])
        x = np.cross(y, z)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, pos
        return T

    def mesh(self, t: float, segments: int = 16) -> tuple[trimesh.Trimesh, np.ndarray]:
        """:func:`human_mesh` at this walker's phase at time ``t``."""
        return human_mesh(self.phase(t), self.height, segments)

    def scene_object(self, t: float, instance_id: int, texture_seed: int = 0, segments: int = 16) -> SceneObject:
        """The walking person at time ``t`` as a :class:`~objmap.world.render.SceneObject` of class ``"human"``."""
        mesh, face_part = self.mesh(t, segments)
        return SceneObject(
            mesh=mesh,
            T_world_object=self.T_world_person(t),
            scale=1.0,
            instance_id=instance_id,
            cls="human",
            face_part=face_part,
            part_colors=HUMAN_PART_COLORS,
            texture_seed=texture_seed,
            texture_frequency=8.0,
            smooth=True,
        )
