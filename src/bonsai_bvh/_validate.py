"""Argument checking at the boundary between Python and the compiled kernels.

Every public function funnels its array arguments through these helpers, so that a kernel only
ever sees C-contiguous float32 / int32 arrays of the right shape (one Numba specialisation per
kernel) and bad input raises a ``TypeError`` or ``ValueError`` that names the parameter and what
was received, before any kernel runs (the style of scikit-image's ``check_nD`` and
scipy's ``check_finite``). The one compiled function called first is ``kernels/scan.py``'s, which
only reads the rays to tell whether one is bad; the row and the message are then found here.
"""

from __future__ import annotations

import numbers

import numpy as np

from .kernels.scan import bad_rays

MAX_COORDINATE = 1.8e18
"""Largest coordinate magnitude of vertices and ray origins (Embree documents the same bound).
Beyond it the products in the watertight test and in box areas leave float32's range, so a hit or
a SAH value could no longer be trusted."""
MIN_DIRECTION = 2.0 ** -64
"""Smallest largest-component magnitude of a ray direction (about 5.4e-20). ``t`` is measured in
units of the direction's length: with a shorter direction, hits inside the coordinate range could
lie beyond float32's range of ``t``."""


def _describe(a) -> str:
    if isinstance(a, np.ndarray):
        return f"array of shape {a.shape} and dtype {a.dtype}"
    return f"{type(a).__name__}"


def _as_real_array(a, name: str) -> np.ndarray:
    """Convert ``a`` to a numpy array of a real (bool excluded) or integer dtype, or raise TypeError."""
    if a is None:
        raise TypeError(f"{name} must be an array, got None")
    try:
        arr = np.asarray(a)
    except Exception as exc:  # ragged lists and the like
        raise TypeError(f"{name} must be convertible to a numeric array, got {_describe(a)}: {exc}") from None
    if arr.dtype == object or arr.dtype.kind not in "iuf":
        raise TypeError(f"{name} must have a real or integer dtype, got {_describe(arr)}")
    return arr


def c_array(arr, dtype) -> np.ndarray:
    """``arr`` as a C-contiguous, writable array of ``dtype``, copied only when it is not one.

    Writable as well: Numba compiles a kernel again for a read-only array (a BVH's own
    ``vertices``, a memory-mapped file, a broadcast row), minutes for the tracers, while the copy
    costs a pass over the input."""
    out = np.ascontiguousarray(arr, dtype=dtype)
    return out if out.flags.writeable else out.copy()


def as_vertices(vertices, name: str = "vertices", check_finite: bool = True) -> np.ndarray:
    """Return ``vertices`` as a C-contiguous ``(V, 3)`` float32 array.

    Raises
    ------
    TypeError
        For non-numeric, complex or boolean input.
    ValueError
        For a wrong shape, no vertices, or (unless ``check_finite=False``) a value that is not
        finite or lies outside ``[-MAX_COORDINATE, MAX_COORDINATE]``.
    """
    arr = _as_real_array(vertices, name)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (V, 3), got {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name} is empty: got shape {arr.shape}")
    with np.errstate(over="ignore", invalid="ignore"):
        out = c_array(arr, np.float32)
    if check_finite:
        check_coordinates(out, arr, name)
    return out


def check_coordinates(out: np.ndarray, original: np.ndarray, name: str) -> None:
    """Raise ``ValueError`` unless every value of the float32 ``(n, 3)`` array ``out`` is finite and
    within ``[-MAX_COORDINATE, MAX_COORDINATE]``; ``original`` is what the caller passed (for the
    message)."""
    if out.size == 0:
        return
    with np.errstate(invalid="ignore"):
        ok = bool(np.abs(out).max() <= MAX_COORDINATE)  # False for NaN too
    if ok:
        return
    finite = np.isfinite(original).all(axis=1) if original.dtype.kind == "f" else np.ones(len(original), bool)
    if not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        raise ValueError(f"{name} must be finite, got {original[bad].tolist()} at row {bad}")
    big = ~(np.abs(out) <= MAX_COORDINATE).all(axis=1)
    bad = int(np.flatnonzero(big)[0])
    raise ValueError(f"{name} must lie within +-{MAX_COORDINATE:g} (float32 arithmetic on larger coordinates "
                     f"overflows), got {original[bad].tolist()} at row {bad}")


def as_faces(faces, n_vertices: int, name: str = "faces") -> np.ndarray:
    """Return ``faces`` as a C-contiguous ``(F, 3)`` int32 array with every index in ``[0, n_vertices)``.

    Raises
    ------
    TypeError
        For a non-integer dtype (floats are accepted only when they hold whole numbers).
    ValueError
        For a wrong shape, no faces, or an index out of range.
    """
    arr = _as_real_array(faces, name)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (F, 3), got {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name} is empty: got shape {arr.shape}; a BVH needs at least one triangle")
    if arr.dtype.kind == "f":
        if not np.isfinite(arr).all() or not (np.floor(arr) == arr).all():
            raise TypeError(f"{name} must hold integer vertex indices, got non-integral values of dtype {arr.dtype}")
    lo, hi = arr.min(), arr.max()
    if lo < 0 or hi >= n_vertices:
        bad_mask = (arr < 0) | (arr >= n_vertices)
        row = int(np.flatnonzero(bad_mask.any(axis=1))[0])
        raise ValueError(
            f"{name} index out of range: row {row} is {arr[row].tolist()}, valid indices are 0..{n_vertices - 1}"
        )
    return c_array(arr, np.int32)


def as_mesh_arrays(vertices, faces, check_finite: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Accept ``(vertices, faces)`` arrays or a mesh object in ``vertices`` (anything with
    ``vertices`` and ``faces`` attributes: our ``Mesh``, a ``trimesh.Trimesh``) and return the
    validated float32 / int32 pair."""
    if faces is None:
        if hasattr(vertices, "vertices") and hasattr(vertices, "faces"):
            vertices, faces = vertices.vertices, vertices.faces
        else:
            raise TypeError(
                "faces is required unless the first argument is a mesh with 'vertices' and 'faces' "
                f"attributes, got {_describe(vertices)}"
            )
    v = as_vertices(vertices, check_finite=check_finite)
    f = as_faces(faces, v.shape[0])
    return v, f


def as_rays(origins, directions) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(origins, directions)`` as C-contiguous ``(n, 3)`` float32 arrays.

    A single ray may be given as ``(3,)`` arrays; one of the two may be ``(3,)`` and is then
    broadcast against the other. Directions need not be normalised (``t`` is measured in units
    of the direction's length) but must be finite, with a component of magnitude at least
    ``MIN_DIRECTION``; origins must lie within ``MAX_COORDINATE``.
    """
    o = _as_real_array(origins, "origins")
    d = _as_real_array(directions, "directions")
    for arr, name in ((o, "origins"), (d, "directions")):
        if not (arr.ndim == 2 and arr.shape[1] == 3) and arr.shape != (3,):
            raise ValueError(f"{name} must have shape (n, 3) or (3,), got {arr.shape}")
    if o.ndim == 1 and d.ndim == 1:
        o, d = o[None], d[None]
    elif o.ndim == 1:
        o = np.broadcast_to(o, d.shape)
    elif d.ndim == 1:
        d = np.broadcast_to(d, o.shape)
    if o.shape[0] != d.shape[0]:
        raise ValueError(f"origins and directions must have the same number of rays, got {o.shape[0]} and {d.shape[0]}")
    with np.errstate(over="ignore", invalid="ignore"):
        o32 = c_array(o, np.float32)
        d32 = c_array(d, np.float32)
    bad_o, bad_d = bad_rays(o32, d32, MAX_COORDINATE, MIN_DIRECTION)  # one pass, reads only
    if bad_o:
        check_coordinates(o32, o, "origins")
    if bad_d:
        if not np.isfinite(d32).all():
            bad = int(np.flatnonzero(~np.isfinite(d32).all(axis=1))[0])
            raise ValueError(f"directions must be finite, got {d[bad].tolist()} at row {bad}")
        big = np.maximum(np.maximum(np.abs(d32[:, 0]), np.abs(d32[:, 1])), np.abs(d32[:, 2]))
        bad = int(np.flatnonzero(big < MIN_DIRECTION)[0])
        if big[bad] == 0:
            raise ValueError(f"directions must be non-zero, got [0, 0, 0] at row {bad}")
        raise ValueError(f"directions must have a component of magnitude >= {MIN_DIRECTION:.3g} (t is measured in "
                         f"units of the direction's length), got {d[bad].tolist()} at row {bad}")
    return o32, d32


def as_ray_bounds(value, n: int, name: str, default: float) -> np.ndarray:
    """Return a ray interval bound (``t_min`` / ``t_max``) as a C-contiguous ``(n,)`` float32 array.

    Accepts a scalar or an ``(n,)`` array; NaN is rejected, ``inf`` is allowed.
    """
    if value is None:
        value = default
    arr = _as_real_array(value, name)
    if arr.ndim == 0:
        if np.isnan(arr):
            raise ValueError(f"{name} must not be NaN")
        return np.full(n, arr, dtype=np.float32)
    elif arr.shape != (n,):
        raise ValueError(f"{name} must be a scalar or have shape ({n},), got {arr.shape}")
    arr = c_array(arr, np.float32)
    if np.isnan(arr).any():
        raise ValueError(f"{name} must not be NaN")
    return arr


def check_int(value, name: str, low: int | None = None, high: int | None = None) -> int:
    """Check that ``value`` is an integer (not bool) within ``[low, high]`` and return it as ``int``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    value = int(value)
    if (low is not None and value < low) or (high is not None and value > high):
        rng = f"[{low if low is not None else '-inf'}, {high if high is not None else 'inf'}]"
        raise ValueError(f"{name} must be in {rng}, got {value}")
    return value


def check_float(value, name: str, low: float | None = None, high: float | None = None,
                low_open: bool = False) -> float:
    """Check that ``value`` is a finite real number within the given range and return it as ``float``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    if low is not None and (value < low or (low_open and value == low)):
        raise ValueError(f"{name} must be {'>' if low_open else '>='} {low}, got {value}")
    if high is not None and value > high:
        raise ValueError(f"{name} must be <= {high}, got {value}")
    return value
