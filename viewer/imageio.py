"""Images on disk: the sRGB encode of SCENE.md §2, PNG / NPY / EXR files, atomic writes.

Renderers produce LINEAR float (H, W, 3) images, row 0 at the top. The file's extension
chooses what is stored:

* ``.png``: ``round(srgb_encode(clamp(C, 0, 1)) * 255)``, 8-bit sRGB (what SCENE.md §2 calls
  *the image written*);
* ``.npy``: linear float32, before the encode (precise comparisons);
* ``.exr``: linear float32 (or half) RGB, scanline, NO_COMPRESSION. No OpenEXR library is
  installed, so a minimal writer and reader of exactly that layout live here.

Files are written atomically (temp file in the same folder, then ``os.replace``) so a crash
never leaves half an image under the final name.
"""

from __future__ import annotations

import io
import os
import struct
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import numpy as np

from lightslab.bake.errors import LightslabError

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


def _float_dtype(x: np.ndarray) -> np.dtype:
    return np.result_type(x.dtype, np.float32)


def srgb_encode(linear: np.ndarray | float) -> np.ndarray:
    """Exact sRGB OETF (IEC 61966-2-1): 12.92 x below 0.0031308, else 1.055 x^(1/2.4) - 0.055.

    Not clamped (callers clamp, as SCENE.md §2 does). float64 in -> float64 out, otherwise
    float32.
    """
    x = np.asarray(linear)
    x = x.astype(_float_dtype(x), copy=False)
    # max() keeps the unused branch away from pow(negative) so np.seterr(all="raise") is safe.
    high = 1.055 * np.power(np.maximum(x, 0.0031308), 1.0 / 2.4) - 0.055
    return np.where(x <= 0.0031308, 12.92 * x, high).astype(x.dtype, copy=False)


def srgb_decode(encoded: np.ndarray | float) -> np.ndarray:
    """Inverse of ``srgb_encode``: x / 12.92 below 0.04045, else ((x + 0.055) / 1.055)^2.4."""
    x = np.asarray(encoded)
    x = x.astype(_float_dtype(x), copy=False)
    high = np.power((np.maximum(x, 0.04045) + 0.055) / 1.055, 2.4)
    return np.where(x <= 0.04045, x / 12.92, high).astype(x.dtype, copy=False)


def _check_rgb(image: np.ndarray, what: str) -> np.ndarray:
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"{what}: expected an (H, W, 3) RGB image, got shape {arr.shape}")
    return arr


def to_png8(linear: np.ndarray) -> np.ndarray:
    """The 8-bit image of SCENE.md §2: ``round(srgb_encode(clamp(C, 0, 1)) * 255)``.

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


# --------------------------------------------------------------------------- OpenEXR

_EXR_MAGIC = 20000630
_EXR_HALF, _EXR_FLOAT, _EXR_UINT = 1, 2, 0
_EXR_DTYPES = {_EXR_UINT: np.dtype("<u4"), _EXR_HALF: np.dtype("<f2"), _EXR_FLOAT: np.dtype("<f4")}


def _attr(name: str, type_name: str, value: bytes) -> bytes:
    return name.encode() + b"\0" + type_name.encode() + b"\0" + struct.pack("<i", len(value)) + value


def _encode_exr(image: np.ndarray, half: bool) -> bytes:
    """Single-part scanline OpenEXR 2.0, channels B, G, R, NO_COMPRESSION, INCREASING_Y."""
    arr = _check_rgb(image, "EXR")
    height, width = arr.shape[:2]
    pixel_type = _EXR_HALF if half else _EXR_FLOAT
    dtype = _EXR_DTYPES[pixel_type]
    channels = b"".join(
        name + b"\0" + struct.pack("<iB3xii", pixel_type, 0, 1, 1) for name in (b"B", b"G", b"R")
    )
    window = struct.pack("<iiii", 0, 0, width - 1, height - 1)
    header = b"".join(
        [
            struct.pack("<ii", _EXR_MAGIC, 2),
            _attr("channels", "chlist", channels + b"\0"),
            _attr("compression", "compression", b"\0"),
            _attr("dataWindow", "box2i", window),
            _attr("displayWindow", "box2i", window),
            _attr("lineOrder", "lineOrder", b"\0"),
            _attr("pixelAspectRatio", "float", struct.pack("<f", 1.0)),
            _attr("screenWindowCenter", "v2f", struct.pack("<ff", 0.0, 0.0)),
            _attr("screenWindowWidth", "float", struct.pack("<f", 1.0)),
            b"\0",
        ]
    )
    # Per scanline: B, G, R planes of W values each (channels in alphabetical order).
    planes = np.ascontiguousarray(arr[:, :, ::-1].transpose(0, 2, 1), dtype=dtype)
    line_bytes = 3 * width * dtype.itemsize
    first = len(header) + 8 * height
    offsets = first + np.arange(height, dtype=np.uint64) * np.uint64(8 + line_bytes)
    chunks = io.BytesIO()
    for y in range(height):
        chunks.write(struct.pack("<ii", y, line_bytes))
        chunks.write(planes[y].tobytes())
    return header + offsets.astype("<u8").tobytes() + chunks.getvalue()


def _decode_exr(data: bytes, path: str) -> np.ndarray:
    """Reader for the layout ``_encode_exr`` writes (any HALF/FLOAT/UINT R, G, B channels)."""

    def fail(why: str) -> LightslabError:
        return LightslabError(f"{path}: cannot read EXR: {why}")

    if len(data) < 8 or struct.unpack_from("<i", data, 0)[0] != _EXR_MAGIC:
        raise fail("not an OpenEXR file (bad magic number)")
    version = struct.unpack_from("<i", data, 4)[0]
    if version & 0xFF != 2:
        raise fail(f"unsupported OpenEXR version {version & 0xFF}")
    if version & (0x200 | 0x800 | 0x1000):
        raise fail("tiled, deep and multi-part files are not supported (scanline only)")
    pos = 8
    attrs: dict[str, tuple[str, bytes]] = {}
    try:
        while data[pos] != 0:
            end = data.index(b"\0", pos)
            name = data[pos:end].decode()
            tend = data.index(b"\0", end + 1)
            type_name = data[end + 1 : tend].decode()
            (size,) = struct.unpack_from("<i", data, tend + 1)
            value = data[tend + 5 : tend + 5 + size]
            if len(value) != size:
                raise fail("truncated header")
            attrs[name] = (type_name, value)
            pos = tend + 5 + size
        pos += 1
    except (IndexError, ValueError, struct.error, UnicodeDecodeError):
        raise fail("truncated or corrupt header") from None
    for required in ("channels", "compression", "dataWindow"):
        if required not in attrs:
            raise fail(f"header has no {required!r} attribute")
    compression = attrs["compression"][1][0]
    if compression != 0:
        raise fail(f"compression {compression} is not supported (only NO_COMPRESSION)")
    x0, y0, x1, y1 = struct.unpack("<iiii", attrs["dataWindow"][1])
    width, height = x1 - x0 + 1, y1 - y0 + 1
    channels: list[tuple[str, np.dtype]] = []
    cl, cpos = attrs["channels"][1], 0
    while cpos < len(cl) and cl[cpos] != 0:
        end = cl.index(b"\0", cpos)
        pixel_type, _, xs, ys = struct.unpack_from("<iB3xii", cl, end + 1)
        if pixel_type not in _EXR_DTYPES or (xs, ys) != (1, 1):
            raise fail("only unsubsampled HALF/FLOAT/UINT channels are supported")
        channels.append((cl[cpos:end].decode(), _EXR_DTYPES[pixel_type]))
        cpos = end + 17
    names = [name for name, _ in channels]
    if not {"R", "G", "B"} <= set(names):
        raise fail(f"expected channels R, G, B, found {names}")
    line_bytes = sum(dt.itemsize for _, dt in channels) * width
    try:
        offsets = np.frombuffer(data, dtype="<u8", count=height, offset=pos)
    except ValueError:
        raise fail("truncated offset table") from None
    out = np.empty((height, width, 3), dtype=np.float32)
    for offset in offsets:
        start = int(offset)
        if start + 8 + line_bytes > len(data):
            raise fail("truncated scanline data")
        y, size = struct.unpack_from("<ii", data, start)
        row = y - y0
        if size != line_bytes or not 0 <= row < height:
            raise fail(f"bad scanline block at offset {start}")
        cursor = start + 8
        for name, dt in channels:
            values = np.frombuffer(data, dtype=dt, count=width, offset=cursor)
            cursor += width * dt.itemsize
            if name in ("R", "G", "B"):
                out[row, :, "RGB".index(name)] = values
    return out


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
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs are ordinary files
        os.replace(tmp, path)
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
    """Linear RGB as an uncompressed scanline OpenEXR (FLOAT, or HALF with ``half``)."""
    data = _encode_exr(np.asarray(linear_rgb, dtype=np.float32), half)
    atomic_write(Path(path), data)


def write_image(path: str | os.PathLike[str], linear_rgb: np.ndarray) -> None:
    """Write a linear float (H, W, 3) image; the extension chooses PNG / NPY / EXR (above)."""
    p = Path(path)
    suffix = _suffix(p)
    image = _check_rgb(linear_rgb, str(p))
    try:
        if suffix == ".png":
            from PIL import Image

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
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    try:
        with Image.open(p) as im:
            if im.mode.startswith("I") or im.mode == "F":
                raise LightslabError(f"{p}: expected an 8-bit PNG, got mode {im.mode}")
            return np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
    except (OSError, UnidentifiedImageError) as exc:
        raise LightslabError(f"{p}: cannot read PNG: {exc}") from None


def read_exr(path: str | os.PathLike[str]) -> np.ndarray:
    """A scanline, uncompressed OpenEXR as linear float32 (H, W, 3) (R, G, B channels)."""
    p = Path(path)
    try:
        return _decode_exr(p.read_bytes(), str(p))
    except OSError as exc:
        raise LightslabError(f"{p}: cannot read image: {exc.strerror or exc}") from None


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
