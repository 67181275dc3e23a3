"""``sensor_msgs/PointCloud2`` decoding and encoding for any field layout, vectorised.

Decoding builds one numpy structured dtype from the message's ``fields`` (offsets,
datatypes, counts, ``point_step`` as the item size, ``is_bigendian`` as the byte order)
and views the data buffer through it — no per-point Python. Row padding
(``row_step > width * point_step``) and organized clouds (``height > 1``) are handled.
No-return points — any of x, y, z non-finite, or x = y = z = 0 exactly (Ouster, Velodyne,
Livox and Hesai drivers use both conventions) — are dropped and counted.

Encoding builds the rosbags ROS 2 ``sensor_msgs/msg/PointCloud2`` instance from an
``(N, 3)`` array, an organized ``(H, W, 3)`` array, or a structured array (any layout, with
padding, e.g. `OUSTER_DTYPE`, the ouster_ros ``PointOS`` layout).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numba import njit

from mapqual.core.base.errors import PointCloudError

# sensor_msgs/PointField datatypes
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
DATATYPE_TO_NUMPY: dict[int, np.dtype] = {
    INT8: np.dtype("i1"),
    UINT8: np.dtype("u1"),
    INT16: np.dtype("i2"),
    UINT16: np.dtype("u2"),
    INT32: np.dtype("i4"),
    UINT32: np.dtype("u4"),
    FLOAT32: np.dtype("f4"),
    FLOAT64: np.dtype("f8"),
}
_NUMPY_TO_DATATYPE = {(dt.kind, dt.itemsize): code for code, dt in DATATYPE_TO_NUMPY.items()}

# ouster_ros PointOS: PCL_ADD_POINT4D (x, y, z, pad), intensity, t, reflectivity, ring,
# ambient, (pad), range, then EIGEN_ALIGN16 padding to 48 bytes.
OUSTER_DTYPE = np.dtype(
    {
        "names": ["x", "y", "z", "intensity", "t", "reflectivity", "ring", "ambient", "range"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u4", "<u2", "<u2", "<u2", "<u4"],
        "offsets": [0, 4, 8, 16, 20, 24, 26, 28, 32],
        "itemsize": 48,
    }
)
XYZ_DTYPE = np.dtype({"names": ["x", "y", "z"], "formats": ["<f4"] * 3, "offsets": [0, 4, 8], "itemsize": 12})

_NATIVE_LITTLE = np.little_endian


def _buffer(msg) -> np.ndarray:
    data = msg.data
    if isinstance(data, np.ndarray):
        return (
            data.view(np.uint8).reshape(-1)
            if data.dtype == np.uint8
            else np.ascontiguousarray(data).view(np.uint8).reshape(-1)
        )
    if isinstance(data, (bytes, bytearray, memoryview)):
        return np.frombuffer(data, dtype=np.uint8)
    return np.asarray(data, dtype=np.uint8)


def _layout(msg, where: str) -> tuple[int, int, int, int, np.ndarray]:
    """Validate geometry; returns (height, width, point_step, n, packed byte buffer)."""
    h, w = int(msg.height), int(msg.width)
    step, row_step = int(msg.point_step), int(msg.row_step)
    buf = _buffer(msg)
    n = h * w
    if n == 0:
        return h, w, step, 0, buf[:0]
    if step <= 0:
        raise PointCloudError(f"{where}: point_step must be positive; got {step}")
    if row_step < w * step:
        raise PointCloudError(f"{where}: row_step {row_step} < width {w} x point_step {step}")
    need = (h - 1) * row_step + w * step
    if buf.size < need:
        raise PointCloudError(
            f"{where}: data has {buf.size} bytes; expected at least {need} for {h}x{w} points "
            f"of point_step {step} and row_step {row_step} (truncated cloud)"
        )
    if row_step == w * step or h == 1:
        return h, w, step, n, buf[: n * step]
    if buf.size < h * row_step:
        buf = np.concatenate([buf, np.zeros(h * row_step - buf.size, np.uint8)])
    rows = buf[: h * row_step].reshape(h, row_step)[:, : w * step]
    return h, w, step, n, np.ascontiguousarray(rows).reshape(-1)


def _fields(msg, step: int, where: str) -> dict[str, tuple[int, np.dtype, int]]:
    out: dict[str, tuple[int, np.dtype, int]] = {}
    for f in msg.fields:
        name, off, dtc, count = str(f.name), int(f.offset), int(f.datatype), int(f.count)
        if dtc not in DATATYPE_TO_NUMPY:
            raise PointCloudError(
                f"{where}: field {name!r} has unsupported PointField datatype {dtc}; "
                "expected 1..8 (INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64)"
            )
        dt = DATATYPE_TO_NUMPY[dtc]
        if count < 1:  # once read as 1; a field of no values has nothing to decode
            raise PointCloudError(
                f"{where}: field {name!r} has PointField count {count}; expected at least 1 value per "
                "point (a corrupt or hand-built message?)"
            )
        if off < 0 or off + dt.itemsize * count > step:
            raise PointCloudError(
                f"{where}: field {name!r} (offset {off}, {count} x {dt.name}) does not fit in point_step "
                f"{step}"
            )
        if name in out:
            raise PointCloudError(f"{where}: field {name!r} appears twice")
        out[name] = (off, dt, count)
    return out


def _xyz_layout(fields: dict, where: str) -> list[tuple[int, np.dtype]]:
    missing = [c for c in "xyz" if c not in fields]
    if missing:
        raise PointCloudError(f"{where}: no {'/'.join(missing)} field; fields are {sorted(fields)}")
    out = []
    for c in "xyz":
        off, dt, count = fields[c]
        if dt.kind != "f" or count != 1:
            raise PointCloudError(
                f"{where}: field {c!r} must be one FLOAT32 or FLOAT64; got {count} x {dt.name}"
            )
        out.append((off, dt))
    return out


def _extract_xyz(raw: np.ndarray, n: int, step: int, xyz: list, bigendian: bool) -> np.ndarray:
    """(n, 3) float32 view or copy of the coordinates."""
    offs = [o for o, _ in xyz]
    f32 = all(dt.itemsize == 4 for _, dt in xyz)
    if f32 and bigendian == (not _NATIVE_LITTLE) and step % 4 == 0 and all(o % 4 == 0 for o in offs):
        cols = raw.view(np.float32).reshape(n, step // 4)
        i = offs[0] // 4
        if offs == [offs[0], offs[0] + 4, offs[0] + 8]:
            return cols[:, i : i + 3]
        return np.stack([cols[:, o // 4] for o in offs], axis=1)
    order = ">" if bigendian else "<"
    dt = np.dtype(
        {
            "names": ["x", "y", "z"],
            "formats": [d.newbyteorder(order) for _, d in xyz],
            "offsets": offs,
            "itemsize": step,
        }
    )
    rec = raw.view(dt)
    out = np.empty((n, 3), dtype=np.float32)
    for k, c in enumerate("xyz"):
        out[:, k] = rec[c]
    return out


@njit(cache=True)
def _compact_kernel(p):
    n = p.shape[0]
    out = np.empty((n, 3), np.float32)
    k = 0
    for i in range(n):
        x = p[i, 0]
        y = p[i, 1]
        z = p[i, 2]
        if np.isfinite(x) and np.isfinite(y) and np.isfinite(z) and (x != 0 or y != 0 or z != 0):
            out[k, 0] = x
            out[k, 1] = y
            out[k, 2] = z
            k += 1
    return out[:k].copy()


@njit(cache=True)
def _mask_kernel(p):
    n = p.shape[0]
    mask = np.empty(n, np.bool_)
    for i in range(n):
        x = p[i, 0]
        y = p[i, 1]
        z = p[i, 2]
        mask[i] = np.isfinite(x) and np.isfinite(y) and np.isfinite(z) and (x != 0 or y != 0 or z != 0)
    return mask


def _valid_mask(xyz: np.ndarray) -> np.ndarray:
    """True for real returns: finite and not the all-zero no-return marker."""
    return _mask_kernel(xyz)


def _compact(xyz: np.ndarray) -> np.ndarray:
    """The real returns of an (n, 3) float32 view, as a contiguous float32 copy."""
    if not xyz.flags.aligned:
        xyz = xyz.copy()
    return _compact_kernel(xyz)


def decode_xyz_fast(msg, where: str = "PointCloud2") -> tuple[np.ndarray, int]:
    """Only the coordinates: ``(points float32 (N, 3) without no-returns, n_noreturn)``."""
    h, w, step, n, raw = _layout(msg, where)
    fields = _fields(msg, step, where)
    xyz = _xyz_layout(fields, where)
    if n == 0:
        return np.empty((0, 3), np.float32), 0
    pts = _extract_xyz(raw, n, step, xyz, bool(msg.is_bigendian))
    points = _compact(pts)
    return points, n - points.shape[0]


def decode_pointcloud2(msg, where: str = "PointCloud2") -> tuple[np.ndarray, dict[str, np.ndarray], int]:
    """Decode any PointCloud2: ``(points (N, 3) float32, {field: values (N,) or (N, count)}, n_noreturn)``.

    Extra fields come back in native byte order for the kept points only, in row-major order
    (row by row for organized clouds). ``where`` names the message in error messages.
    """
    h, w, step, n, raw = _layout(msg, where)
    fields = _fields(msg, step, where)
    xyz = _xyz_layout(fields, where)
    extra_names = [k for k in fields if k not in ("x", "y", "z")]
    if n == 0:
        empty = {
            k: np.empty((0,) + ((fields[k][2],) if fields[k][2] > 1 else ()), fields[k][1])
            for k in extra_names
        }
        return np.empty((0, 3), np.float32), empty, 0
    big = bool(msg.is_bigendian)
    pts = _extract_xyz(raw, n, step, xyz, big)
    if not pts.flags.aligned:
        pts = pts.copy()
    mask = _valid_mask(pts)
    kept = int(np.count_nonzero(mask))
    all_kept = kept == n
    points = np.ascontiguousarray(pts, dtype=np.float32) if all_kept else _compact(pts)
    extras: dict[str, np.ndarray] = {}
    if extra_names:
        order: Literal["<", ">"] = ">" if big else "<"
        dt = np.dtype(
            {
                "names": extra_names,
                "formats": [
                    (fields[k][1].newbyteorder(order), (fields[k][2],))
                    if fields[k][2] > 1
                    else fields[k][1].newbyteorder(order)
                    for k in extra_names
                ],
                "offsets": [fields[k][0] for k in extra_names],
                "itemsize": step,
            }
        )
        rec = raw.view(dt)
        for k in extra_names:
            col = rec[k] if all_kept else rec[k][mask]
            extras[k] = np.ascontiguousarray(col).astype(col.dtype.newbyteorder("="), copy=False)
    return points, extras, n - kept


def cloud_fields(msg) -> list[dict]:
    """The field list of a PointCloud2 as plain dicts (for `mapqual info`)."""
    return [
        {"name": str(f.name), "offset": int(f.offset), "datatype": int(f.datatype), "count": int(f.count)}
        for f in msg.fields
    ]


# encoding ------------------------------------------------------------------------------
def _datatype_of(name: str, dt: np.dtype) -> tuple[int, int]:
    count = 1
    if dt.subdtype is not None:
        dt, shape = dt.subdtype
        count = int(np.prod(shape))
    code = _NUMPY_TO_DATATYPE.get((dt.kind, dt.itemsize))
    if code is None:
        raise PointCloudError(
            f"field {name!r}: numpy dtype {dt.str!r} has no PointField datatype; "
            "use int8/uint8/int16/uint16/int32/uint32/float32/float64"
        )
    return code, count


def _packed_dtype(extra: dict[str, np.ndarray], n: int) -> np.dtype:
    formats: list[str | np.dtype | tuple]
    names, formats, offsets = ["x", "y", "z"], ["<f4"] * 3, [0, 4, 8]
    off, align = 12, 4
    for k, v in extra.items():
        v = np.asarray(v)
        if v.shape[0] != n:
            raise PointCloudError(f"field {k!r} has {v.shape[0]} values for {n} points")
        base = v.dtype.newbyteorder("<")
        _datatype_of(k, base)
        fmt = (base, v.shape[1:]) if v.ndim > 1 else base
        size = base.itemsize
        off = -(-off // size) * size
        names.append(k)
        formats.append(fmt)
        offsets.append(off)
        off += size * int(np.prod(v.shape[1:]))
        align = max(align, min(size, 8))
    return np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": -(-off // align) * align}
    )


def make_structured(xyz: np.ndarray, dtype: np.dtype = OUSTER_DTYPE, **fields) -> np.ndarray:
    """A zero-initialised structured array of ``dtype`` holding ``xyz`` and extra ``fields``.

    ``xyz`` may be ``(N, 3)`` or organized ``(H, W, 3)``; the result has shape ``(N,)`` or
    ``(H, W)``. Fields of ``dtype`` not given stay zero (padding bytes are zero too, so the
    encoded bytes are deterministic).
    """
    xyz = np.asarray(xyz)
    if xyz.shape[-1] != 3 or xyz.ndim not in (2, 3):
        raise PointCloudError(f"points must be (N, 3) or (H, W, 3); got shape {xyz.shape}")
    out = np.zeros(xyz.shape[:-1], dtype=dtype)
    for k, c in enumerate("xyz"):
        out[c] = xyz[..., k]
    for name, values in fields.items():
        if name not in (dtype.names or ()):
            raise PointCloudError(f"field {name!r} is not in the layout {dtype.names}")
        out[name] = np.asarray(values).reshape(out[name].shape)
    return out


def encode_pointcloud2(
    points: np.ndarray,
    frame_id: str = "",
    stamp_ns: int = 0,
    fields: dict[str, np.ndarray] | None = None,
    shape: tuple[int, int] | None = None,
    is_bigendian: bool = False,
    store=None,
):
    """Build a ROS 2 ``sensor_msgs/msg/PointCloud2`` (rosbags class instance).

    points: ``(N, 3)`` floats (float32 x y z), ``(H, W, 3)`` (organized), or a structured
        array of any layout with float x, y, z fields (``OUSTER_DTYPE``, see `make_structured`).
    fields: extra per-point arrays appended to an ``(N, 3)`` input, naturally aligned.
    shape: ``(height, width)`` of an organized cloud (default ``(1, N)`` unless the input
        is 2-D organized). No-returns stay in the data as given (NaN or zeros).
    """
    from mapqual.formats.recordings.ros_types import POINTCLOUD2, make_header, ros2_typestore

    store = store or ros2_typestore()
    arr = np.asarray(points)
    if arr.dtype.names is None:
        if arr.ndim == 3 and arr.shape[-1] == 3:
            shape = shape or arr.shape[:2]
            arr = arr.reshape(-1, 3)
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise PointCloudError(
                f"points must be (N, 3), (H, W, 3) or a structured array; got shape {arr.shape}"
            )
        n_in = arr.shape[0]
        extra = {}
        for k, v in (fields or {}).items():
            v = np.asarray(v)
            if v.size == n_in:
                v = v.reshape(n_in)
            elif n_in and v.size % n_in == 0:
                v = v.reshape(n_in, -1)
            else:
                raise PointCloudError(f"field {k!r} has {v.size} values for {n_in} points")
            extra[k] = v
        dtype = _packed_dtype(extra, arr.shape[0])
        rec = np.zeros(arr.shape[0], dtype=dtype)
        for i, c in enumerate("xyz"):
            rec[c] = arr[:, i]
        for k, v in extra.items():
            rec[k] = v
    else:
        if fields:
            raise PointCloudError("extra fields cannot be added to a structured array; add them to its dtype")
        if arr.ndim == 2:
            shape = shape or arr.shape
        rec = arr.reshape(-1)
        for c in "xyz":
            if c not in (rec.dtype.names or ()):
                raise PointCloudError(f"structured points need x, y, z fields; got {rec.dtype.names}")
    n = rec.shape[0]
    h, w = (1, n) if shape is None else (int(shape[0]), int(shape[1]))
    if h * w != n:
        raise PointCloudError(f"organized shape {h}x{w} does not match {n} points")
    dt = rec.dtype
    order = ">" if is_bigendian else "<"
    names = list(dt.names)
    target = np.dtype(
        {
            "names": names,
            "formats": [
                dt.fields[k][0].newbyteorder(order)
                if dt.fields[k][0].subdtype is None
                else (dt.fields[k][0].subdtype[0].newbyteorder(order), dt.fields[k][0].subdtype[1])
                for k in names
            ],
            "offsets": [dt.fields[k][1] for k in names],
            "itemsize": dt.itemsize,
        }
    )
    out = np.zeros(n, dtype=target)
    for k in names:
        out[k] = rec[k]
    pf = store.types["sensor_msgs/msg/PointField"]
    pfields = []
    for k in sorted(names, key=lambda k: dt.fields[k][1]):
        code, count = _datatype_of(k, dt.fields[k][0])
        pfields.append(pf(name=k, offset=int(dt.fields[k][1]), datatype=code, count=count))
    xyz = np.stack([rec["x"], rec["y"], rec["z"]], axis=1) if n else np.empty((0, 3))
    dense = bool(n == 0 or _valid_mask(np.ascontiguousarray(xyz, dtype=np.float32)).all())
    return store.types[POINTCLOUD2](
        header=make_header(stamp_ns, frame_id, store),
        height=h,
        width=w,
        fields=pfields,
        is_bigendian=bool(is_bigendian),
        point_step=int(dt.itemsize),
        row_step=int(dt.itemsize) * w,
        data=out.view(np.uint8).reshape(-1),
        is_dense=dense,
    )
