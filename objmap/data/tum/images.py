r"""Decoding the images of a TUM sequence: colour, depth and instance masks, with their modes checked.

Colour is 8-bit RGB(A); depth 16-bit (metres = value / depth_factor, 0 = no measurement) or 32-bit float in
metres (PIL mode "F": NaN / inf = no measurement, read as 0; negative values refused); an instance mask 8-bit
(mode L, or P: the palette index is the id) or 16-bit. Headers are probed when a sequence is opened (a
truncated PNG is caught there), pixels read when a frame is.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from objmap.data.frame import DataError
from objmap.data.tum.textfiles import _is_folder


def _open(path: Path, what: str) -> Image.Image:
    """Open an image lazily (header only), turning every failure into a DataError naming the file."""
    _is_folder(path, f"the {what} (an image file)")
    if not path.is_file():
        raise DataError(f"{path}: {what} not found")
    try:
        return Image.open(path)
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as e:
        raise DataError(f"{path}: cannot read the {what} ({e})") from None


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


_PNG_END = b"IEND\xaeB`\x82"


def _probe(path: Path, what: str) -> tuple[str, tuple[int, int]]:
    """``(mode, (width, height))`` from the image header, and for a PNG a check that the file is complete
    (its last chunk, IEND, is there: a truncated PNG fails here rather than when its pixels are decoded)."""
    with _open(path, what) as im:
        mode, size, fmt = im.mode, im.size, im.format
    if fmt == "PNG":
        with open(path, "rb") as f:
            head = f.read(len(_PNG_SIGNATURE))
            f.seek(0, os.SEEK_END)
            n = f.tell()
            f.seek(max(0, n - 1024))
            tail = f.read()
        if head == _PNG_SIGNATURE and _PNG_END not in tail:
            raise DataError(f"{path}: truncated {what} ({n} bytes, no PNG end chunk): the file is incomplete")
    return mode, size


def _pixels(path: Path, im: Image.Image, what: str) -> np.ndarray:
    try:
        return np.array(im)
    except (OSError, ValueError, SyntaxError) as e:  # truncated or corrupt data
        raise DataError(f"{path}: cannot read the {what} ({e})") from None


_SIXTEEN_BIT = ("I;16", "I;16L", "I;16B", "I;16N", "I")


_EIGHT_BIT = ("L", "P", "1", "LA", "PA")


_FLOAT_DEPTH = ("F",)


_MASK_MODES = ("L", "P", *_SIXTEEN_BIT)


def _check_depth_mode(path: Path, mode: str) -> None:
    if mode in _SIXTEEN_BIT or mode in _FLOAT_DEPTH:
        return
    got = "8-bit" if mode in _EIGHT_BIT else f"mode {mode}"
    raise DataError(
        f"{path}: expected 16-bit depth, got {got} (a depth image holds depth_factor units per metre in 16 bits, "
        f"or metres as 32-bit floats)"
    )


def _check_mask_mode(path: Path, mode: str) -> None:
    if mode not in _MASK_MODES:
        raise DataError(
            f"{path}: expected an 8- or 16-bit instance mask (one channel, mode L, P or I;16: 0 = background, "
            f"else the instance id), got mode {mode}"
        )


def _check_rgb_mode(path: Path, mode: str) -> None:
    if mode not in ("RGB", "RGBA"):
        raise DataError(f"{path}: expected an 8-bit colour image (RGB), got mode {mode}")


def _as_uint16(path: Path, a: np.ndarray, what: str) -> np.ndarray:
    if a.dtype != np.uint16:
        if a.min(initial=0) < 0 or a.max(initial=0) > 65535:
            raise DataError(f"{path}: expected 16-bit {what} values in [0, 65535]")
        a = a.astype(np.uint16)
    return a


def _depth_metres(path: Path, im: Image.Image, depth_factor: float) -> np.ndarray:
    """The depth image in metres, float32 :math:`(H, W)`, 0 where there is no measurement.

    16-bit images hold ``depth_factor`` units per metre; 32-bit float images (mode ``F``, e.g. a TIFF) hold
    metres, NaN and infinities meaning no measurement (written as 0); negative depths are refused.
    """
    _check_depth_mode(path, im.mode)
    if im.mode in _FLOAT_DEPTH:
        a = _pixels(path, im, "depth image").astype(np.float32)
        finite = np.isfinite(a)
        if np.any(a[finite] < 0):
            raise DataError(f"{path}: expected depth >= 0 in metres (0, NaN or inf = no measurement), found negative")
        a[~finite] = 0.0
        return a
    raw = _as_uint16(path, _pixels(path, im, "depth image"), "depth")
    return (raw.astype(np.float64) / depth_factor).astype(np.float32)
