"""Images of a BVH's scene: shaded, depth, and a traversal-cost heat map (the slides' "whiter
pixels means higher cost"), and a PNG writer that needs no imaging library.

``render`` returns an ``(height, width, 3)`` uint8 array; ``write_png`` uses Pillow when it is
installed and a small zlib encoder otherwise; ``write_image`` writes the format the file's suffix
names (PNG always, the others through Pillow). Both write through a temporary file so that an
interrupted write never leaves a truncated image behind (``_atomic.write_atomic``: missing folders
are created, the umask applies, errors name the image's path).
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from ._atomic import write_atomic
from .rays import Camera, face_normals

MODES = ("shaded", "depth", "heat")


def _heat_colormap(x: np.ndarray) -> np.ndarray:
    """Black -> blue -> red -> yellow -> white for ``x`` in [0, 1]; ``(n, 3)`` float in [0, 1]."""
    stops = np.array([[0, 0, 0], [0.1, 0.1, 0.6], [0.8, 0.1, 0.1], [1.0, 0.85, 0.1], [1, 1, 1]], np.float64)
    pos = np.clip(x, 0, 1) * (len(stops) - 1)
    i = np.minimum(pos.astype(int), len(stops) - 2)
    f = (pos - i)[:, None]
    return stops[i] * (1 - f) + stops[i + 1] * f


def render(bvh, camera: Camera, mode: str = "shaded", width: int = 4) -> np.ndarray:
    """Render the BVH's mesh from ``camera``.

    Parameters
    ----------
    bvh : BVH
    camera : Camera
    mode : {"shaded", "depth", "heat"}
        ``shaded``: headlight Lambert shading of the geometric normal; ``depth``: distance, near
        bright; ``heat``: node visits + triangle tests per pixel.
    width : {2, 4, 8}
        Layout traced.

    Returns
    -------
    (camera.height, camera.width, 3) uint8
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    o, d = camera.rays()
    if mode == "heat":
        st = bvh.traversal_stats(o, d, width=width)
        cost = (st["node_visits"] + st["triangle_tests"]).astype(np.float64)
        scale = np.percentile(cost, 99.5) if cost.size else 1.0
        rgb = _heat_colormap(cost / max(scale, 1.0))
    else:
        hits = bvh.intersect(o, d, width=width)
        hit = hits.face >= 0
        ys = np.repeat(np.linspace(1.0, 0.0, camera.height), camera.width)
        rgb = np.empty((len(o), 3))
        rgb[:] = (0.55 + 0.3 * ys)[:, None] * np.array([[0.75, 0.85, 1.0]])  # sky gradient
        if mode == "shaded" and hit.any():
            n = face_normals(bvh.vertices, bvh.faces, hits.face[hit]).astype(np.float64)
            lam = np.abs((n * d[hit]).sum(1))
            base = np.array([0.9, 0.85, 0.75])
            rgb[hit] = (0.15 + 0.85 * lam)[:, None] * base
        elif mode == "depth" and hit.any():
            t = hits.t[hit].astype(np.float64)
            lo, hi = t.min(), t.max()
            g = 1 - (t - lo) / (hi - lo) if hi > lo else np.ones_like(t)
            rgb[hit] = (0.1 + 0.9 * g)[:, None]
    return (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8).reshape(camera.height, camera.width, 3)


def _png_bytes(image: np.ndarray) -> bytes:
    h, w, c = image.shape
    raw = b"".join(b"\x00" + image[y].tobytes() for y in range(h))

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    color = {1: 0, 3: 2, 4: 6}[c]
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, color, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


_OTHER_IMAGE_SUFFIXES = (".jpg", ".jpeg", ".bmp", ".gif", ".tif", ".tiff", ".webp", ".ppm", ".tga")


def _as_image(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] not in (1, 3, 4) or 0 in img.shape:
        raise ValueError(f"image must be a non-empty uint8 array of shape (h, w[, 1|3|4]), got {img.dtype} {img.shape}")
    return np.ascontiguousarray(img)


def write_png(path, image: np.ndarray) -> Path:
    """Write an ``(h, w, 3)`` (or ``(h, w)``, ``(h, w, 4)``) uint8 image as PNG, atomically.

    Raises ``ValueError`` for a file name ending in another image format's suffix (``.jpg`` ...:
    use :func:`write_image`), ``OSError`` naming `path` when it cannot be written.
    """
    path = Path(path)
    if path.suffix.lower() in _OTHER_IMAGE_SUFFIXES:
        raise ValueError(f"{path}: write_png writes PNG, but the name ends in {path.suffix} (write_image writes "
                         f"the format a suffix names)")
    img = _as_image(image)

    def write(fh):
        try:
            from PIL import Image
        except ImportError:
            fh.write(_png_bytes(img))
            return
        Image.fromarray(img[:, :, 0] if img.shape[2] == 1 else img).save(fh, format="PNG")

    return write_atomic(path, write)


def image_format(path) -> str:
    """The image format :func:`write_image` writes for `path`'s suffix (``"PNG"``, ``"JPEG"`` ...).

    Raises
    ------
    ValueError
        For a suffix that names no format Pillow writes, or any suffix but ``.png`` without Pillow.
    """
    suffix = Path(path).suffix.lower()
    if suffix == ".png":
        return "PNG"
    try:
        from PIL import Image
    except ImportError:
        raise ValueError(f"{path}: writing {suffix or 'a file without a suffix'} needs Pillow "
                         f"(pip install pillow); .png works without it") from None
    Image.init()
    fmt = Image.registered_extensions().get(suffix)
    if fmt is None or fmt not in Image.SAVE:
        known = sorted(e for e, f in Image.registered_extensions().items() if f in Image.SAVE)
        raise ValueError(f"{path}: no image format for the suffix {suffix or '(none)'!r}; Pillow writes "
                         f"{', '.join(known[:12])} ...")
    return fmt


def write_image(path, image: np.ndarray) -> Path:
    """Write an image in the format its file name's suffix names, atomically.

    ``.png`` is written with or without Pillow (see :func:`write_png`); any other suffix Pillow
    knows (``.jpg``, ``.bmp``, ``.tif``, ``.webp`` ...) through Pillow, alpha dropped for formats
    without it.

    Parameters
    ----------
    path : str or os.PathLike
    image : (h, w), (h, w, 1), (h, w, 3) or (h, w, 4) uint8

    Raises
    ------
    ValueError
        For an unknown suffix, a suffix other than ``.png`` without Pillow, or a bad image array.
    OSError
        Naming `path`, when it cannot be written.
    """
    path = Path(path)
    fmt = image_format(path)
    if fmt == "PNG":
        return write_png(path, image)
    img = _as_image(image)
    from PIL import Image

    pil = Image.fromarray(img[:, :, 0] if img.shape[2] == 1 else img)
    if pil.mode == "RGBA" and fmt in ("JPEG", "BMP", "PPM"):
        pil = pil.convert("RGB")
    return write_atomic(path, lambda fh: pil.save(fh, format=fmt))
