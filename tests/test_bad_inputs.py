"""The battery of bad inputs: every corrupted input or bad setting ends its command with one line on stderr.

A tiny valid TUM-layout sequence (3 frames of 64x48, ``camera.json``, ``groundtruth.txt``, ``masks/`` with one
chair) is written with numpy/PIL, then corrupted one way per case. ``infer.py`` runs in this process through
its own ``__main__`` block (``runpy``: the same code path as the command, without a Python start-up per case);
each command also runs once as a real subprocess (:class:`TestCommands`). Each bad case must exit with status 2,
the last line of stderr must be ``<command>: error: ...`` naming the file or the key, stderr must hold no
traceback, and no output that looks complete may be left behind. The inputs that are legitimately acceptable
(lists out of order, float depth with NaN, 8-bit masks with a detector's per-frame JSON) must map and write
outputs without a NaN.
"""

from __future__ import annotations

import json
import os
import re
import runpy
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hydra.core.global_hydra import GlobalHydra
from PIL import Image

from objmap.cli import ArgumentParser, error_message, fail, one_line, run_main
from objmap.data.frame import DataError
from objmap.networks.io import default_weights

ROOT = Path(__file__).resolve().parents[1]
W, H, N = 64, 48, 3
CAMERA = {"width": W, "height": H, "fx": 50.0, "fy": 50.0, "cx": 31.5, "cy": 23.5, "depth_factor": 5000}
QUIET = ["output.tensorboard=false", "output.summary=false"]


def stamp(k: int) -> str:
    return f"{1.0 + k / 30.0:.6f}"


def depth_name(k: int) -> str:
    return f"depth/{stamp(k)}.png"


def rgb_name(k: int) -> str:
    return f"rgb/{stamp(k)}.png"


def mask_name(k: int) -> str:
    return f"masks/{stamp(k)}.png"


def frame_json_name(k: int) -> str:
    return f"masks/{stamp(k)}.json"


def build_sequence(root: Path, n: int = N) -> Path:
    """A valid sequence: a textured wall at 2 m with a chair-sized box at 1.5 m in front, a static camera."""
    rng = np.random.default_rng(0)
    for d in ("rgb", "depth", "masks"):
        (root / d).mkdir(parents=True, exist_ok=True)
    depth = np.full((H, W), 2.0)
    depth[12:40, 20:44] = 1.5
    mask = np.zeros((H, W), np.uint16)
    mask[12:40, 20:44] = 1
    for k in range(n):
        Image.fromarray(rng.integers(0, 256, (H, W, 3), dtype=np.uint8)).save(root / rgb_name(k))
        Image.fromarray((depth * 5000).astype(np.uint16)).save(root / depth_name(k))
        Image.fromarray(mask).save(root / mask_name(k))
    (root / "rgb.txt").write_text("# timestamp filename\n" + "".join(f"{stamp(k)} {rgb_name(k)}\n" for k in range(n)))
    (root / "depth.txt").write_text("".join(f"{stamp(k)} {depth_name(k)}\n" for k in range(n)))
    (root / "groundtruth.txt").write_text("".join(f"{stamp(k)} 0 0 0 0 0 0 1\n" for k in range(n)))
    (root / "camera.json").write_text(json.dumps(CAMERA))
    (root / "masks/instances.json").write_text('{"1": "chair"}')
    return root


@pytest.fixture
def seq(tmp_path: Path) -> Path:
    return build_sequence(tmp_path / "seq")


# ---------------------------------------------------------------------------------------------- corruptions
def _save(path: Path, array: np.ndarray, mode: str | None = None) -> None:
    Image.fromarray(array, mode=mode).save(path)


def _set_json(path: Path, **values) -> None:
    path.write_text(json.dumps({**json.loads(path.read_text()), **values}))


def _drop_json(path: Path, key: str) -> None:
    data = json.loads(path.read_text())
    del data[key]
    path.write_text(json.dumps(data))


def _replace_in(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new))


def _folder_instead(path: Path) -> None:
    path.unlink()
    path.mkdir()


def _float_depth(root: Path, k: int, metres: np.ndarray) -> None:
    """Frame ``k``'s depth as a 32-bit float TIFF in metres (its mask renamed to match)."""
    tiff = f"depth/{stamp(k)}.tiff"
    Image.fromarray(metres.astype(np.float32), mode="F").save(root / tiff)
    _replace_in(root / "depth.txt", depth_name(k), tiff)
    (root / mask_name(k)).rename(root / f"masks/{stamp(k)}.tiff")


def _corrupt_pixels(path: Path) -> None:
    """Zero the start of a PNG's compressed pixels, keeping its header and end chunk."""
    data = bytearray(path.read_bytes())
    i = data.index(b"IDAT") + 8
    data[i : i + 32] = bytes(32)
    path.write_bytes(bytes(data))


def _garbage(path: Path) -> Path:
    path.write_bytes(bytes(range(256)) * 4)
    return path


# (id, corruption of the sequence folder, extra overrides, regex the error line must match after the prefix).
# The regexes name the file or the key. Errors at open time come before the mapper's networks are loaded.
DATA_CASES = [
    ("missing-rgb.txt", lambda r: (r / "rgb.txt").unlink(), [], r"seq/rgb\.txt: not found"),
    ("missing-depth.txt", lambda r: (r / "depth.txt").unlink(), [], r"seq/depth\.txt: not found"),
    ("empty-rgb.txt", lambda r: (r / "rgb.txt").write_text("# nothing\n"), [], r"rgb\.txt: lists no images"),
    ("binary-rgb.txt", lambda r: _garbage(r / "rgb.txt"), [], r"rgb\.txt:\d+: not a text file"),
    (
        "malformed-rgb.txt",
        lambda r: _replace_in(r / "rgb.txt", f"{stamp(1)} {rgb_name(1)}", "one-point-oh"),
        [],
        r"rgb\.txt:3: expected 'timestamp filename', got 'one-point-oh'",
    ),
    (
        "repeated-timestamp",
        lambda r: _replace_in(r / "rgb.txt", f"{stamp(1)} ", f"{stamp(0)} "),
        [],
        r"rgb\.txt:3: timestamp 1\.000000 repeats line 2",
    ),
    (
        "depth.txt-is-a-folder",
        lambda r: _folder_instead(r / "depth.txt"),
        [],
        r"depth\.txt: is a folder, expected a text file",
    ),
    (
        "depth-png-is-a-folder",
        lambda r: _folder_instead(r / depth_name(1)),
        [],
        re.escape(depth_name(1)) + r": is a folder, expected a depth image",
    ),
    (
        "missing-depth-png",
        lambda r: (r / depth_name(2)).unlink(),
        [],
        re.escape(depth_name(2)) + r": depth image listed in .*depth\.txt not found",
    ),
    (
        "truncated-depth-png",
        lambda r: (r / depth_name(1)).write_bytes(
            (r / depth_name(1)).read_bytes()[: (r / depth_name(1)).stat().st_size // 2]
        ),
        [],
        re.escape(depth_name(1)) + r": truncated depth image .*incomplete",
    ),
    (
        "garbage-depth-png",
        lambda r: _garbage(r / depth_name(0)),
        [],
        re.escape(depth_name(0)) + r": cannot read the depth image",
    ),
    (
        "8-bit-depth",
        lambda r: _save(r / depth_name(1), np.full((H, W), 7, np.uint8)),
        [],
        re.escape(depth_name(1)) + r": expected 16-bit depth, got 8-bit",
    ),
    (
        "rgb-png-as-depth",
        lambda r: _save(r / depth_name(0), np.zeros((H, W, 3), np.uint8)),
        [],
        re.escape(depth_name(0)) + r": expected 16-bit depth, got mode RGB",
    ),
    (
        "depth-and-rgb-sizes-differ",
        lambda r: _save(r / depth_name(2), np.zeros((H, W + 8), np.uint16)),
        [],
        re.escape(rgb_name(2)) + r" is 64x48 but .*" + re.escape(depth_name(2)) + r" is 72x48",
    ),
    (
        "no-association",
        lambda r: (r / "depth.txt").write_text("".join(f"{100 + k} {depth_name(k)}\n" for k in range(N))),
        [],
        r"rgb\.txt, .*depth\.txt: no rgb/depth pairs within max_difference",
    ),
    ("garbage-camera.json", lambda r: _garbage(r / "camera.json"), [], r"camera\.json: not valid JSON"),
    (
        "incomplete-camera.json",
        lambda r: _drop_json(r / "camera.json", "fy"),
        [],
        r"camera\.json: missing key\(s\) 'fy'",
    ),
    (
        "negative-focal-length",
        lambda r: _set_json(r / "camera.json", fx=-50.0),
        [],
        r"camera\.json: 'fx' must be positive, got -50\.0",
    ),
    (
        "nan-in-camera.json",
        lambda r: (r / "camera.json").write_text(json.dumps(CAMERA).replace("31.5", "NaN")),
        [],
        r"camera\.json: 'cx' must be a finite number, got nan",
    ),
    (
        "camera.json-size",
        lambda r: _set_json(r / "camera.json", width=640, height=480),
        [],
        r"camera\.json: says 640x480, but .*" + re.escape(depth_name(0)) + " is 64x48",
    ),
    (
        "no-intrinsics",
        lambda r: (r / "camera.json").unlink(),
        [],
        r"seq: no camera\.json, and the folder name 'seq' names no TUM camera",
    ),
    (
        "garbage-groundtruth-line",
        lambda r: _replace_in(r / "groundtruth.txt", f"{stamp(1)} 0 0 0 0 0 0 1", "1.0333 x y z"),
        [],
        r"groundtruth\.txt:2: expected 8 numbers",
    ),
    ("garbage-instances.json", lambda r: _garbage(r / "masks/instances.json"), [], r"instances\.json: not valid JSON"),
    (
        "instances.json-bad-id",
        lambda r: (r / "masks/instances.json").write_text('{"chair": 1}'),
        [],
        r"instances\.json: key 'chair' is not an instance id",
    ),
    (
        "missing-mask-png",
        lambda r: (r / mask_name(1)).unlink(),
        [],
        re.escape(mask_name(1)) + r": instance mask of frame 1 .* not found",
    ),
    (
        "mask-of-the-wrong-size",
        lambda r: _save(r / mask_name(2), np.zeros((H // 2, W // 2), np.uint16)),
        [],
        re.escape(mask_name(2)) + r": is 32x24, expected 64x48",
    ),
    (
        "colour-mask",
        lambda r: _save(r / mask_name(0), np.zeros((H, W, 3), np.uint8)),
        [],
        re.escape(mask_name(0)) + r": expected an 8- or 16-bit instance mask .*got mode RGB",
    ),
    (
        "garbage-frame-json",
        lambda r: (r / frame_json_name(1)).write_text('{"1": {"class": "chair", "score": 0.9'),
        [],
        re.escape(frame_json_name(1)) + r": not valid JSON",
    ),
    (
        "frame-json-score-out-of-range",
        lambda r: (r / frame_json_name(0)).write_text('{"1": {"class": "chair", "score": 93}}'),
        [],
        re.escape(frame_json_name(0)) + r": id 1: 'score' must be a number in \[0, 1\], got 93",
    ),
    (
        "no-instances.json-nor-frame-json",
        lambda r: (r / "masks/instances.json").unlink(),
        [],
        r"masks/instances\.json: not found, and .*" + re.escape(frame_json_name(0)) + r" \(frame 0\) neither",
    ),
    # read with the frame's pixels (frame 0: the mapper is built, no frame is mapped)
    (
        "mask-id-not-in-instances.json",
        lambda r: _save(r / mask_name(0), np.full((H, W), 5, np.uint16)),
        ["segmentation=none"],
        re.escape(mask_name(0)) + r": instance id\(s\) \[5\] are not listed in .*instances\.json",
    ),
    (
        "corrupt-depth-pixels",
        lambda r: _corrupt_pixels(r / depth_name(0)),
        ["segmentation=none"],
        re.escape(depth_name(0)) + r": cannot read the depth image",
    ),
    (
        "negative-float-depth",
        lambda r: _float_depth(r, 0, np.full((H, W), -1.0)),
        ["segmentation=none"],
        r"depth/1\.000000\.tiff: expected depth >= 0 in metres",
    ),
]

SETTING_CASES = [
    ("unknown-top-level-key", ["foo=1"], r"unknown key 'foo'; valid keys at the top level: .*data, mapper"),
    ("unknown-mapper-key", ["mapper.nonexistent=1"], r"unknown key 'mapper\.nonexistent'; valid keys under mapper:"),
    (
        "misspelt-key",
        ["mapper.min_pixel=3"],
        r"unknown key 'mapper\.min_pixel' \(did you mean 'mapper\.min_pixels'\?\)",
    ),
    ("appended-mapper-key", ["+mapper.nonexistent=1"], r"mapper: unknown settings \['nonexistent'\]"),
    ("unknown-segmentation", ["segmentation=foo"], r"Could not find 'segmentation/foo'.*options .*gt, maskrcnn, none"),
    ("malformed-override", ["data.stride=[1"], r"no viable alternative at input '\[1'"),
    ("override-without-value", ["data.root"], r"Error parsing override 'data\.root'"),
    ("downsample-0", ["data.downsample=0"], r"data\.downsample: expected an integer >= 1"),
    ("stride-0", ["data.stride=0"], r"data\.stride: expected an integer >= 1, got 0"),
    ("stride-negative", ["data.stride=-2"], r"data\.stride: expected an integer >= 1, got -2"),
    ("start-beyond-the-end", ["data.start=7"], r"data\.start=7: beyond the last frame of .*seq \(3 frames: 0\.\.2\)"),
    ("start-not-a-number", ["data.start=first"], r"data\.start: expected an integer >= 0, got 'first'"),
    ("stop-before-start", ["data.start=2", "data.stop=1"], r"data\.stop=1: selects no frame after data\.start=2"),
    ("bad-segmenter-setting", ["segmentation.min_pixels=0"], r"segmentation: min_pixels: expected an integer >= 1"),
    ("bad-viz", ["viz=open3d"], r"viz: expected null or 'rerun', got 'open3d'"),
    (
        "solve-weight-beyond-1",
        ["mapper.motion_solve_weight=2"],
        r"mapper\.motion_solve_weight: expected a number in \[0, 1\], got 2",
    ),
    ("switch-not-a-bool", ["mapper.nocs_restart=maybe"], r"mapper\.nocs_restart: expected true or false, got 'maybe'"),
    (
        "solve-rotation-weight-negative",
        ["mapper.motion_solve_weight_rotation=-0.5"],
        r"mapper\.motion_solve_weight_rotation: expected a number in \[0, 1\], got -0\.5",
    ),
    (
        "wide-reach-not-beyond-the-reach",
        ["mapper.motion_wide_reach=1"],
        r"mapper\.motion_wide_reach: expected a factor > 1 or null, got 1",
    ),
    (
        "reference-overlap-beyond-1",
        ["mapper.reference_overlap=2"],
        r"mapper\.reference_overlap: expected a fraction in \[0, 1\], got 2",
    ),
    (
        "negative-rescale-views",
        ["mapper.rescale_views=-1"],
        r"mapper\.rescale_views: expected an integer >= 0, got -1",
    ),
    (
        "negative-rescale-ratio",
        ["mapper.rescale_ratio=-0.1"],
        r"mapper\.rescale_ratio: expected a number >= 0, got -0.1",
    ),
    (
        "negative-mesh-fused-weight",
        ["mapper.mesh_fused_weight=-1"],
        r"mapper\.mesh_fused_weight: expected a number >= 0, got -1",
    ),
    (
        "boolean-mesh-fused-weight",
        ["mapper.mesh_fused_weight=true"],
        r"mapper\.mesh_fused_weight: expected a number >= 0, got True",
    ),
    (
        "word-reference-surface",
        ["mapper.reference_surface=maybe"],
        r"mapper\.reference_surface: expected true or false, got 'maybe'",
    ),
    (
        "number-refine-trajectory",
        ["mapper.refine_trajectory=2"],
        r"mapper\.refine_trajectory: expected true or false, got 2",
    ),
    (
        "reorient-margin-of-one",
        ["mapper.reorient_margin=1"],
        r"mapper\.reorient_margin: expected a fraction in \[0, 1\) or null, got 1",
    ),
    ("unset-env-interpolation", ["data.root=${oc.env:OBJMAP_NO_SUCH_VARIABLE}"], r"OBJMAP_NO_SUCH_VARIABLE"),
]


def run_infer(args: list[str], capsys) -> tuple[int, str]:
    """``python infer.py ARGS`` in this process, through infer.py's ``__main__`` block: ``(status, stderr)``."""
    GlobalHydra.instance().clear()
    argv = sys.argv
    sys.argv = [str(ROOT / "infer.py"), *args]
    capsys.readouterr()
    try:
        with pytest.raises(SystemExit) as exit_:
            runpy.run_path(str(ROOT / "infer.py"), run_name="__main__")
    finally:
        sys.argv = argv
        GlobalHydra.instance().clear()
    return exit_.value.code, capsys.readouterr().err


def assert_one_line_error(code: int, err: str, prog: str, match: str) -> str:
    """Status 2, the last stderr line ``<prog>: error: ...`` matching ``match``, no traceback; the line."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, err[-3000:]
    assert lines, "nothing on stderr"
    last = lines[-1]
    assert last.startswith(f"{prog}: error: "), err[-3000:]
    assert re.search(match, last), f"{match!r} not in {last!r}"
    assert "Traceback" not in err, err[-3000:]
    return last


def assert_no_complete_output(out: Path) -> None:
    for name in ("camera.txt", "metrics.json", "summary.png"):
        assert not (out / name).exists(), f"{name} written by a run that failed at the door"


class TestInferBadData:
    @pytest.mark.parametrize("corrupt, extra, match", [c[1:] for c in DATA_CASES], ids=[c[0] for c in DATA_CASES])
    def test_one_line_naming_the_file(self, seq, tmp_path, capsys, corrupt, extra, match):
        corrupt(seq)
        out = tmp_path / "out"
        code, err = run_infer([f"data.root={seq}", f"hydra.run.dir={out}", *QUIET, *extra], capsys)
        assert_one_line_error(code, err, "infer.py", match)
        assert_no_complete_output(out)

    def test_missing_folder(self, tmp_path, capsys):
        code, err = run_infer([f"data.root={tmp_path / 'nope'}", f"hydra.run.dir={tmp_path / 'out'}"], capsys)
        assert_one_line_error(code, err, "infer.py", r"data\.root: .*nope is not a folder")

    def test_file_as_root(self, seq, tmp_path, capsys):
        code, err = run_infer([f"data.root={seq / 'rgb.txt'}", f"hydra.run.dir={tmp_path / 'out'}"], capsys)
        assert_one_line_error(code, err, "infer.py", r"data\.root: .*rgb\.txt is not a folder")

    def test_error_in_a_later_frame_leaves_only_the_frames_done(self, seq, tmp_path, capsys):
        """Pixels that only fail to decode at frame 1: the error names the file; frame 0's outputs stay on disk
        (crash-safe writes), valid and without NaN, and no metrics.json claims a finished run."""
        _corrupt_pixels(seq / depth_name(1))
        out = tmp_path / "out"
        code, err = run_infer([f"data.root={seq}", f"hydra.run.dir={out}", "segmentation=none", *QUIET], capsys)
        assert_one_line_error(code, err, "infer.py", re.escape(depth_name(1)) + ": cannot read the depth image")
        assert not (out / "metrics.json").exists()
        poses = [ln for ln in (out / "camera.txt").read_text().splitlines() if not ln.startswith("#")]
        assert len(poses) == 1 and "nan" not in poses[0].lower()


class TestInferBadSettings:
    @pytest.mark.parametrize("args, match", [c[1:] for c in SETTING_CASES], ids=[c[0] for c in SETTING_CASES])
    def test_one_line_naming_the_key(self, seq, tmp_path, capsys, args, match):
        out = tmp_path / "out"
        code, err = run_infer([f"data.root={seq}", f"hydra.run.dir={out}", *QUIET, *args], capsys)
        assert_one_line_error(code, err, "infer.py", match)
        assert_no_complete_output(out)

    @pytest.mark.parametrize(
        "weights, match",
        [
            ("garbage", r"garbage\.pt: not a readable objmap weights file"),
            ("deepsdf", r"deepsdf\.pt: holds the 'deepsdf' network, expected 'nocs'"),
            ("missing", r"missing\.pt: no such weights file"),
        ],
    )
    def test_bad_weights_file(self, seq, tmp_path, capsys, weights, match):
        path = {
            "garbage": _garbage(tmp_path / "garbage.pt"),
            "deepsdf": default_weights("deepsdf"),
            "missing": tmp_path / "missing.pt",
        }[weights]
        out = tmp_path / "out"
        args = [f"data.root={seq}", f"hydra.run.dir={out}", f"mapper.weights.nocs={path}", *QUIET]
        code, err = run_infer(args, capsys)
        assert_one_line_error(code, err, "infer.py", match)
        assert_no_complete_output(out)


def _text_outputs_have_no_nan(out: Path) -> list[Path]:
    files = [p for p in out.rglob("*") if p.suffix in (".txt", ".json") and p.is_file()]
    for p in files:
        assert "nan" not in p.read_text().lower(), p
    for p in out.rglob("*.ply"):
        mesh = trimesh.load(p, force="mesh")
        assert np.isfinite(mesh.vertices).all(), p
    return files


class TestInferAcceptableInput:
    """Inputs that look odd but are valid: mapped, with outputs free of NaN."""

    def test_lists_out_of_order_are_sorted(self, seq, tmp_path, capsys):
        for name in ("rgb.txt", "depth.txt"):
            lines = (seq / name).read_text().splitlines()
            (seq / name).write_text("\n".join(lines[::-1]) + "\n")
        out = tmp_path / "out"
        code, err = run_infer([f"data.root={seq}", f"hydra.run.dir={out}", "segmentation=none", *QUIET], capsys)
        assert code == 0, err[-3000:]
        stamps = [float(ln.split()[0]) for ln in (out / "camera.txt").read_text().splitlines() if ln[0] != "#"]
        assert stamps == sorted(stamps) and len(stamps) == N
        assert (out / "metrics.json") in _text_outputs_have_no_nan(out)

    def test_float_depth_with_nan_and_inf(self, seq, tmp_path, capsys):
        metres = np.full((H, W), 2.0)
        metres[12:40, 20:44] = 1.5
        metres[:4, :4], metres[-4:, -4:] = np.nan, np.inf
        _float_depth(seq, 1, metres)
        out = tmp_path / "out"
        code, err = run_infer([f"data.root={seq}", f"hydra.run.dir={out}", "segmentation=none", *QUIET], capsys)
        assert code == 0, err[-3000:]
        poses = [ln for ln in (out / "camera.txt").read_text().splitlines() if ln[0] != "#"]
        assert len(poses) == N
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["camera"]["ATE"] < 0.05  # a static camera, tracked through the float frame
        _text_outputs_have_no_nan(out)

    def test_8_bit_palette_masks_with_a_detector_json_per_frame(self, seq, tmp_path, capsys):
        """The layout a detector writes: 8-bit 'P' masks and masks/<stem>.json, no instances.json."""
        (seq / "masks/instances.json").unlink()
        for k in range(N):
            m = np.array(Image.open(seq / mask_name(k))).astype(np.uint8)
            Image.fromarray(m, mode="L").convert("P").save(seq / mask_name(k))
            (seq / frame_json_name(k)).write_text(json.dumps({"1": {"class": "chair", "score": 0.9}}))
        out = tmp_path / "out"
        args = [f"data.root={seq}", f"hydra.run.dir={out}", "data.stop=2", *QUIET]
        code, err = run_infer(args, capsys)
        assert code == 0, err[-3000:]
        metas = sorted(out.glob("objects/*/meta.json"))
        assert metas and json.loads(metas[0].read_text())["class"] == "chair"
        _text_outputs_have_no_nan(out)


# ------------------------------------------------------------------------------------------- the commands
def _subprocess_cases(tmp: Path) -> dict[str, tuple[list[str], dict, str, str]]:
    """id -> (command line, extra environment, prefix of the error line, regex it must match)."""
    seq = build_sequence(tmp / "seq")
    (seq / "depth.txt").unlink()
    garbage = _garbage(tmp / "garbage.pt")
    py = sys.executable
    return {
        "infer-unknown-key": ([py, "infer.py", "foo=1"], {}, "infer.py", r"unknown key 'foo'"),
        "infer-bad-data": (
            [py, "infer.py", f"data.root={seq}", f"hydra.run.dir={tmp / 'out'}"],
            {},
            "infer.py",
            r"seq/depth\.txt: not found",
        ),
        "train-unknown-override": (
            [py, "train.py", "task=render_fit", "trainer.nonexistent=1"],
            {},
            "train.py",
            r"unknown key 'trainer\.nonexistent'; valid keys under trainer: .*max_epochs",
        ),
        "train-bad-trainer-count": (
            [py, "train.py", "task=render_fit", "trainer.max_epochs=zero"],
            {},
            "train.py",
            r"trainer\.max_epochs: expected an integer >= -1 .*, got 'zero'",
        ),
        "train-unknown-task": ([py, "train.py", "task=nope"], {}, "train.py", r"unknown task 'nope'; .*render_fit"),
        "eval-garbage-weights": (
            [py, "-m", "objmap.eval.nets", "net=nocs", f"weights={garbage}", f"root={tmp}"],
            {},
            "objmap.eval.nets",
            r"garbage\.pt: not a readable objmap weights file",
        ),
        "prepare-bad-task": (
            [py, "-m", "objmap.data.prepare", "task=segmentation", f"out={tmp / 'cache'}"],
            {},
            "objmap.data.prepare",
            r"task.*'segmentation'.*nocs",
        ),
        "prepare-pipeline-bad-frames": (
            [py, "-m", "objmap.data.prepare", "task=pipeline", f"out={tmp / 'cache'}", "min_frames=9"],
            {},
            "objmap.data.prepare",
            r"min_frames: expected 1 <= min_frames <= frames, got 9",
        ),
        "make_sequence-bad-preset": (
            [py, "-m", "objmap.world.make_sequence", f"out={tmp / 'made'}", "preset=kitchen"],
            {},
            "objmap.world.make_sequence",
            r"preset='kitchen': unknown preset; expected one of \['cluttered', 'demo'",
        ),
        "export-missing-ckpt": (
            [py, "-m", "objmap.training.export", f"ckpt={tmp / 'none.ckpt'}", "net=nocs"],
            {},
            "objmap.training.export",
            r"ckpt: no checkpoint at .*none\.ckpt",
        ),
        "objmap-bench-bad-data": (
            [py, "-m", "objmap.bench.timing", f"data={seq}", "frames=2", f"out={tmp / 'bench'}"],
            {},
            "objmap.bench.timing",
            r"infer\.py .*seq/depth\.txt: not found",
        ),
        "bench-bad-argument": (
            [py, "bench/bench_tsdf.py", "--reps", "many"],
            {},
            "bench_tsdf.py",
            r"argument --reps: invalid int value: 'many'",
        ),
    }


@pytest.fixture(scope="module")
def command_results(tmp_path_factory) -> dict[str, tuple[subprocess.CompletedProcess, str, str]]:
    """Every subprocess case, run two at a time (each pays a Python start-up and the imports)."""
    tmp = tmp_path_factory.mktemp("commands")
    cases = _subprocess_cases(tmp)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for k in ("OBJMAP_DEBUG", "HYDRA_FULL_ERROR"):
        env.pop(k, None)

    def run(item):
        key, (cmd, extra, _, _) = item
        return key, subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env={**env, **extra}, timeout=300)

    with ThreadPoolExecutor(max_workers=2) as pool:
        done = dict(pool.map(run, cases.items()))
    return {k: (done[k], prog, match) for k, (_, _, prog, match) in cases.items()}


SUBPROCESS_IDS = [
    "infer-unknown-key",
    "infer-bad-data",
    "train-unknown-override",
    "train-unknown-task",
    "eval-garbage-weights",
    "prepare-bad-task",
    "prepare-pipeline-bad-frames",
    "make_sequence-bad-preset",
    "export-missing-ckpt",
    "objmap-bench-bad-data",
    "bench-bad-argument",
]


class TestCommands:
    @pytest.mark.parametrize("case", SUBPROCESS_IDS)
    def test_one_line_on_stderr(self, command_results, case):
        r, prog, match = command_results[case]
        assert_one_line_error(r.returncode, r.stderr, prog, match)

    def test_bench_script_with_bad_data(self, seq, capsys):
        """A project error inside a bench script (run in this process through its ``__main__`` block)."""
        (seq / "depth.txt").unlink()
        argv = sys.argv
        sys.argv = ["bench_camera_tracking.py", "--root", str(seq)]
        try:
            with pytest.raises(SystemExit) as e:
                runpy.run_path(str(ROOT / "bench" / "bench_camera_tracking.py"), run_name="__main__")
        finally:
            sys.argv = argv
        err = capsys.readouterr().err
        assert_one_line_error(e.value.code, err, "bench_camera_tracking.py", r"seq/depth\.txt: not found")

    def test_eval_nets_bad_net_in_process(self, capsys):
        from objmap.eval.nets import main

        code = main(["net=resnet"])
        assert_one_line_error(code, capsys.readouterr().err, "objmap.eval.nets", r"need net= one of .*got net='resnet'")

    @pytest.mark.parametrize(
        "argv, match",
        [
            (["net=completion", "pose_jitter=4,0.015"], r"pose_jitter: expected three numbers >= 0, .*'4,0\.015'"),
            (["net=completion", "pose_jitter=4,-1,0"], r"pose_jitter: expected three numbers >= 0"),
            (["net=nocs", "pose_jitter=4,0.015,0.03"], r"pose_jitter: only for net=completion, got net=nocs"),
        ],
    )
    def test_eval_nets_bad_pose_jitter_in_process(self, capsys, argv, match):
        from objmap.eval.nets import main

        assert_one_line_error(main(argv), capsys.readouterr().err, "objmap.eval.nets", match)

    def test_bad_allocator_setting_is_one_line(self, monkeypatch, capsys):
        """``OBJMAP_MALLOC`` is read by every command before its work (``run_main``)."""
        from objmap.cli import run_main

        monkeypatch.setenv("OBJMAP_MALLOC", "jemalloc")
        ran = []
        code = run_main("infer.py", lambda: ran.append(1))
        assert_one_line_error(code, capsys.readouterr().err, "infer.py", r"OBJMAP_MALLOC: expected 'heap' or 'system'")
        assert not ran

    @pytest.mark.parametrize("env", ["OBJMAP_DEBUG", "HYDRA_FULL_ERROR"])
    def test_debug_variables_give_the_traceback(self, env):
        r = subprocess.run(
            [sys.executable, "infer.py", "mapper.nonexistent=1"],
            capture_output=True,
            text=True,
            cwd=ROOT,
            env={**os.environ, env: "1"},
            timeout=120,
        )
        assert r.returncode != 0
        assert "Traceback (most recent call last)" in r.stderr and "nonexistent" in r.stderr
        assert "infer.py: error:" not in r.stderr


# ------------------------------------------------------------------------------------------- objmap.cli
class TestCliModule:
    def test_one_line_joins_lines_and_lists(self):
        text = (
            "In 'infer': Could not find 'segmentation/foo'\n\nAvailable options in 'segmentation':\n\tgt\n\tnone\n"
            "Config search path:\n\tprovider=hydra, path=pkg://hydra.conf"
        )
        assert (
            one_line(text)
            == "In 'infer': Could not find 'segmentation/foo'; Available options in 'segmentation': gt, none"
        )

    def test_fail_prints_one_line(self, capsys):
        assert fail("prog", "first line\n  second line") == 2
        assert capsys.readouterr().err == "prog: error: first line; second line\n"

    def test_project_errors_are_user_errors(self):
        from objmap.data.frame import Frame
        from objmap.geometry.checks import ShapeError
        from objmap.networks.io import WeightsError

        assert error_message(DataError("a.png: expected 16-bit depth")) == "a.png: expected 16-bit depth"
        assert error_message(WeightsError("w.pt: no such weights file")) == "w.pt: no such weights file"
        assert error_message(ShapeError("K: expected shape [3, 3]")) == "K: expected shape [3, 3]"
        assert error_message(FileNotFoundError(2, "No such file or directory", "x.ckpt")) == (
            "x.ckpt: No such file or directory"
        )
        frame = Frame(0, 0.0, *([None] * 3))
        with pytest.raises(ValueError) as e:  # raised by objmap's own check: a user error
            frame.downsample(0)
        assert error_message(e.value) == "factor: expected an integer >= 1, got 0"

    def test_bugs_keep_their_traceback(self):
        for make in (lambda: 1 / 0, lambda: {}["k"], lambda: json.loads("{"), lambda: np.linspace(0, 1, -1)):
            with pytest.raises(Exception) as e:
                make()
            assert error_message(e.value) is None, type(e.value)

    def test_run_main_returns_2_for_a_user_error_and_reraises_a_bug(self, capsys):
        def bad_data():
            raise DataError("seq/depth.txt: not found")

        assert run_main("cmd", bad_data) == 2
        assert capsys.readouterr().err == "cmd: error: seq/depth.txt: not found\n"
        with pytest.raises(ZeroDivisionError):
            run_main("cmd", lambda: 1 / 0)
        assert run_main("cmd", lambda: 3) == 3 and run_main("cmd", lambda: {"metrics": 1}) == 0

    def test_debug_reraises_and_the_environment_is_restored(self, monkeypatch):
        monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
        seen = {}

        def bad():
            seen["hydra"] = os.environ.get("HYDRA_FULL_ERROR")
            raise DataError("x")

        monkeypatch.setenv("OBJMAP_DEBUG", "1")
        with pytest.raises(DataError):
            run_main("cmd", bad)
        assert seen["hydra"] == "1" and "HYDRA_FULL_ERROR" not in os.environ

    def test_argument_parser_error_is_one_line(self, capsys):
        parser = ArgumentParser(prog="bench_x.py")
        parser.add_argument("--reps", type=int)
        with pytest.raises(SystemExit) as e:
            parser.parse_args(["--reps", "x"])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("bench_x.py: error: argument --reps: invalid int value")
