"""Images on disk: the sRGB encode of docs/SCENE.md §2, PNG / NPY / EXR files, atomic writes.

Renderers produce LINEAR float (H, W, 3) images, row 0 at the top. The file's extension
chooses what is stored:

* ``.png``: ``round(srgb_encode(clamp(C, 0, 1)) * 255)``, 8-bit sRGB (what docs/SCENE.md §2 calls
  *the image written*);
* ``.npy``: linear float32, before the encode (precise comparisons);
* ``.exr``: linear float32 (or half) RGB, scanline, ZIP-compressed (lossless), through the
  OpenEXR project's own Python bindings (``openexr`` on PyPI); any scanline or tiled file with
  R, G, B channels (or RGB / RGBA) reads back.

Files are written atomically (temp file in the same folder, then ``os.replace``) so a crash
never leaves half an image under the final name.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import numpy as np
from PIL import Image, UnidentifiedImageError

from lightslab.core.color import srgb_decode, srgb_encode
from lightslab.core.errors import LightslabError
from lightslab.core.files import publish

__all__ = [
    "IMAGE_EXTENSIONS",
    "read_exr",
    "read_image",
    "read_png8",
    "srgb_decode",
    "srgb_encode",
    "to_png8",
    "write_exr",
    "write_image",
]

IMAGE_EXTENSIONS = (".png", ".npy", ".exr")


def _check_rgb(image: np.ndarray, what: str) -> np.ndarray:
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"{what}: expected an (H, W, 3) RGB image, got shape {arr.shape}")
    return arr


def to_png8(linear: np.ndarray) -> np.ndarray:
    """The 8-bit image of docs/SCENE.md §2: ``round(srgb_encode(clamp(C, 0, 1)) * 255)``.

    Computed in float64 and rounded half up, so the result does not depend on the input
    precision. NaN is refused: it would become an arbitrary byte and hide a renderer bug.
    """
    arr = _check_rgb(linear, "to_png8")
    if arr.dtype == np.uint8:
        raise ValueError("to_png8: expected a linear float image, got uint8 (already encoded?)")
    c = np.asarray(arr, dtype=np.float64)
    if np.isnan(c).any():
        raise ValueError(f"to_png8: {int(np.isnan(c).any(axis=2).sum())} pixels are NaN")
    encoded = srgb_encode(np.clip(c, 0.0, 1.0))
    return np.floor(encoded * 255.0 + 0.5).astype(np.uint8)


# --------------------------------------------------------------------------- files


def atomic_write(path: Path, write: Callable[[BinaryIO], None] | bytes) -> None:
    """Write through a temp file in the same folder, then rename over ``path``: ``write`` is
    the bytes, or a function writing them to the open file. Nothing is left half-written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            if isinstance(write, bytes):
                fh.write(write)
            else:
                write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        publish(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in IMAGE_EXTENSIONS:
        raise LightslabError(
            f"{path}: unknown image extension {path.suffix!r}; expected one of " + ", ".join(IMAGE_EXTENSIONS)
        )
    return suffix


def write_exr(path: str | os.PathLike[str], linear_rgb: np.ndarray, half: bool = False) -> None:
    """Linear RGB as a ZIP-compressed scanline OpenEXR (FLOAT, or HALF with ``half``)."""
    # OpenEXR loads only when an .exr file is read or written
    import OpenEXR

    p = Path(path)
    image = _check_rgb(np.asarray(linear_rgb), str(p))
    pixels = np.ascontiguousarray(image, dtype=np.float16 if half else np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    # OpenEXR writes to a path: write a temp file beside the target, then rename it over.
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp.exr", dir=p.parent)
    os.close(fd)
    try:
        with OpenEXR.File(header, {"RGB": pixels}) as f:
            f.write(tmp)
        publish(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_image(path: str | os.PathLike[str], linear_rgb: np.ndarray) -> None:
    """Write a linear float (H, W, 3) image; the extension chooses PNG / NPY / EXR (above)."""
    p = Path(path)
    suffix = _suffix(p)
    image = _check_rgb(linear_rgb, str(p))
    try:
        if suffix == ".png":
            png = Image.fromarray(to_png8(image))
            atomic_write(p, lambda fh: png.save(fh, format="PNG"))
        elif suffix == ".npy":
            arr = np.ascontiguousarray(image, dtype=np.float32)
            atomic_write(p, lambda fh: np.save(fh, arr, allow_pickle=False))
        else:
            write_exr(p, image)
    except OSError as exc:
        raise LightslabError(f"{p}: cannot write image: {exc.strerror or exc}") from None


def read_png8(path: str | os.PathLike[str]) -> np.ndarray:
    """An 8-bit PNG as stored: uint8 (H, W, 3) sRGB (grey and alpha converted to RGB)."""

    p = Path(path)
    try:
        with Image.open(p) as im:
            if im.mode.startswith("I") or im.mode == "F":
                raise LightslabError(f"{p}: expected an 8-bit PNG, got mode {im.mode}")
            return np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
    except (OSError, UnidentifiedImageError) as exc:
        raise LightslabError(f"{p}: cannot read PNG: {exc}") from None


def read_exr(path: str | os.PathLike[str]) -> np.ndarray:
    """An OpenEXR file's R, G, B channels as linear float32 (H, W, 3)."""
    # OpenEXR loads only when an .exr file is read or written
    import OpenEXR

    p = Path(path)
    if not p.is_file():
        raise LightslabError(f"{p}: cannot read image: no such file")
    try:
        with OpenEXR.File(str(p)) as f:
            channels = {name: c.pixels for name, c in f.channels().items()}
    except (RuntimeError, ValueError, OSError) as exc:
        raise LightslabError(f"{p}: cannot read EXR: {exc}") from None
    if "RGB" in channels or "RGBA" in channels:
        rgb = channels.get("RGB", channels.get("RGBA"))[..., :3]
    elif {"R", "G", "B"} <= channels.keys():
        rgb = np.dstack([channels[c] for c in "RGB"])
    else:
        raise LightslabError(f"{p}: cannot read EXR: expected R, G, B channels, found {sorted(channels)}")
    return np.asarray(rgb, dtype=np.float32)


def read_image(path: str | os.PathLike[str]) -> np.ndarray:
    """Read an image as LINEAR float32 (H, W, 3): PNG is sRGB-decoded, NPY / EXR as stored."""
    p = Path(path)
    suffix = _suffix(p)
    if suffix == ".png":
        return srgb_decode(read_png8(p).astype(np.float32) / 255.0)
    try:
        if suffix == ".npy":
            arr = np.load(p, allow_pickle=False)
        else:
            arr = read_exr(p)
    except OSError as exc:
        raise LightslabError(f"{p}: cannot read image: {exc.strerror or exc}") from None
    except ValueError as exc:  # np.load on a corrupt / pickled file
        raise LightslabError(f"{p}: not a valid .npy image: {exc}") from None
    if arr.ndim != 3 or arr.shape[2] != 3 or not np.issubdtype(arr.dtype, np.number):
        raise LightslabError(f"{p}: expected an (H, W, 3) numeric image, got {arr.shape} {arr.dtype}")
    return np.asarray(arr, dtype=np.float32)
