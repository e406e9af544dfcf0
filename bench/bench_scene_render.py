"""Per-frame render time at 320x240: room + 3 objects (5k, 10k, 20k faces) + a walking human (5k faces)."""

import sys
import time
from pathlib import Path

import numpy as np
import torch
import trimesh

from objmap.cli import ArgumentParser, run_main
from objmap.geometry.camera import look_at
from objmap.world.human import HumanWalker
from objmap.world.render import DepthNoise, SceneObject, default_intrinsics, random_lights, render
from objmap.world.room import Room


def main() -> None:
    ArgumentParser(description=__doc__).parse_args()  # no options: --help, and a stray argument is refused
    room, K = Room(), default_intrinsics(320, 240)
    meshes = [
        trimesh.creation.icosphere(4),
        trimesh.creation.torus(1.0, 0.4, major_sections=100, minor_sections=50),
        trimesh.creation.icosphere(5),
    ]
    walker = HumanWalker(start=[-2, 0, 1.0], end=[2, 0, 0.5], speed=1.2)
    lights = random_lights(0, 4, room)
    f64 = dict(dtype=torch.float64)
    eye, target, up = (torch.tensor(v, **f64) for v in ([0.0, 1.5, -2.8], [0.0, 0.6, 0.5], [0.0, 1.0, 0.0]))
    T = look_at(eye, target, up).numpy()

    def objects(t):
        out = []
        for k, m in enumerate(meshes):
            Tw = trimesh.transformations.rotation_matrix(0.5 * t + k, [0, 1, 0])
            Tw[:3, 3] = [-1.2 + 1.2 * k, 0.4, 0.3 * np.sin(t + k)]
            out.append(SceneObject(m, Tw, 0.35, k + 1, "chair", texture_seed=k))
        return out + [walker.scene_object(t, 4)]

    for label, kw in [
        ("default", {}),
        ("noise", dict(noise=DepthNoise(), rng=0)),
        ("shadows", dict(shadows=True)),
        ("shadows+noise", dict(shadows=True, noise=DepthNoise(), rng=0)),
    ]:
        render(room, objects(0), lights, K, T, **kw)
        wall, cpu = [], []
        for i in range(10):
            objs = objects(0.1 * i)
            t0, c0 = time.perf_counter(), time.process_time()
            out = render(room, objs, lights, K, T, **kw)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        print(
            f"{label:14s} wall median {np.median(wall) * 1e3:6.1f} ms (min {np.min(wall) * 1e3:6.1f}), "
            f"cpu median {np.median(cpu) * 1e3:6.1f} ms"
        )
    t0 = time.perf_counter()
    [walker.scene_object(0.1 * i, 4) for i in range(10)]
    print(
        f"human_mesh + SceneObject per frame {(time.perf_counter() - t0) * 100:.1f} ms; faces",
        sum(len(o.mesh.faces) for o in objs) + len(room.mesh.faces),
        "; classes",
        out.classes,
    )


if __name__ == "__main__":
    sys.exit(run_main(Path(__file__).name, main))
