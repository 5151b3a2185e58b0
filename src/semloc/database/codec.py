"""The place database's record codec: byte planes, raw-DEFLATEd (see :class:`Layout`).

A record's elements are fixed-width little-endian fields, split into byte planes (byte 0
of every element, then byte 1, ...); the near-constant planes are raw-DEFLATEd, the
near-random ones (low mantissa bytes of floats, low byte of point counts: DEFLATE cannot
shrink them) follow as they are. Measured against plain arrays + zlib on 2,000 synthetic
places (``semloc.bench.synth``): 677 bytes of blobs per place against 861, i.e. about 860
against 1,040 bytes per place on disk, so the planes keep a place under 1 KB.
"""

from __future__ import annotations

import functools
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

# ---------------------------------------------------------------------------- the codec


@dataclass(frozen=True)
class Layout:
    """How one kind of record is laid out: fixed-width little-endian fields per element.

    fields: (name, dtype[, count]) in element order; raw: byte planes stored as they are
    (bytes that are close to uniformly random, such as the low mantissa bytes of floats,
    which DEFLATE cannot shrink and only spends time on); every other plane is DEFLATEd.
    """

    fields: tuple[tuple, ...]
    raw: tuple[int, ...] = ()

    @property
    def widths(self) -> list[int]:
        return [np.dtype(f[1]).itemsize * (f[2] if len(f) > 2 else 1) for f in self.fields]

    @property
    def width(self) -> int:
        return sum(self.widths)

    @property
    def order(self) -> np.ndarray:
        """Plane permutation: the compressed planes first, then the raw ones."""
        packed = [p for p in range(self.width) if p not in self.raw]
        return np.array(packed + list(self.raw), dtype=np.int64)

    def pack(self, columns: Sequence[np.ndarray]) -> np.ndarray:
        """(T, P) uint8 planes from per-field arrays (T,) or (T, c), cast to field dtypes."""
        parts = []
        for col, f in zip(columns, self.fields):
            a = np.ascontiguousarray(np.asarray(col).astype(f[1], copy=False))
            parts.append(a.reshape(len(a), f[2] if len(f) > 2 else 1).view(np.uint8))
        return np.hstack(parts)

    def unpack(self, planes: np.ndarray) -> list[np.ndarray]:
        """Inverse of :meth:`pack`: per field a (T,) or (T, c) array of the field dtype."""
        out, at = [], 0
        for f, w in zip(self.fields, self.widths):
            a = np.ascontiguousarray(planes[:, at : at + w]).view(f[1])
            out.append(a if len(f) > 2 else a.reshape(-1))
            at += w
        return out


# bosw / boswp: nonzero entries as (gap to the previous index, count)
SPARSE = Layout((("delta", "<u2"), ("count", "<u4")))
# objects: word, centre, radius, points; the three low bytes of each float32 and the low
# byte of the point count are raw
OBJECTS = Layout(
    (("word", "u1"), ("center", "<f4", 3), ("radius", "<f4"), ("points", "<u4")),
    raw=(1, 2, 3, 5, 6, 7, 9, 10, 11, 13, 14, 15, 17),
)


_inflate = functools.partial(zlib.decompress, wbits=-15)


def _plane_offsets(indptr: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Byte c of element j of row r (k_r elements from s_r) sits at ``base + c * step``:
    returns (T,) int64 base ``width * s_r + j`` and (T,) int64 step ``k_r``."""
    k = np.diff(indptr)
    start = np.repeat(indptr[:-1], k)
    base = (width - 1) * start + np.arange(int(indptr[-1]), dtype=np.int64)
    return base, np.repeat(k, k)


def encode_planes(planes: np.ndarray, indptr: np.ndarray, layout: Layout) -> list[bytes]:
    """Per row: DEFLATE(its compressed planes) followed by its raw planes, as is.

    planes: (T, P) uint8, element t's P bytes (:meth:`Layout.pack`); indptr: (n + 1,)
    row partition of the T elements. Inside a row the planes follow ``layout.order``,
    each plane holding that byte of every element of the row (plane-major), so the
    near-constant bytes (high bytes of counts, float exponents) sit side by side.
    Returns n ``bytes``.
    """
    planes = np.ascontiguousarray(planes, dtype=np.uint8)[:, layout.order]
    width = layout.width
    indptr = np.asarray(indptr, dtype=np.int64)
    out = np.empty(planes.size, dtype=np.uint8)
    base, step = _plane_offsets(indptr, width)
    for c in range(width):
        out[base + c * step] = planes[:, c]
    view = memoryview(out)
    starts = (width * indptr[:-1]).tolist()
    splits = (width * indptr[:-1] + (width - len(layout.raw)) * np.diff(indptr)).tolist()
    ends = (width * indptr[1:]).tolist()
    # raw DEFLATE (no zlib header / checksum: SQLite guards its pages)
    compress = functools.partial(zlib.compress, level=6, wbits=-15)
    if not layout.raw:
        return [compress(view[a:b]) for a, b in zip(starts, ends)]
    return [compress(view[a:m]) + view[m:b] for a, m, b in zip(starts, splits, ends)]


def _split_inflate(blob: bytes) -> tuple[bytes, bytes]:
    """(inflated compressed part, raw tail) of one record."""
    d = zlib.decompressobj(wbits=-15)
    head = d.decompress(blob)
    if not d.eof:
        raise ValueError("truncated compressed record")
    return head, d.unused_data


def decode_planes(blobs: Sequence[bytes], layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`encode_planes`: n blobs -> (T, P) uint8 planes, (n+1,) indptr.

    Raises ValueError (or zlib.error) when a blob is not a record of this layout.
    """
    width, n_raw = layout.width, len(layout.raw)
    if n_raw:
        parts = list(map(_split_inflate, blobs))
        raw = [h + t for h, t in parts]
        k = np.fromiter((len(h) for h, _ in parts), np.int64, len(parts)) // (width - n_raw)
        tails = np.fromiter((len(t) for _, t in parts), np.int64, len(parts))
        nbytes = np.fromiter(map(len, raw), np.int64, len(raw))
        bad = np.flatnonzero((tails != n_raw * k) | (nbytes != width * k))
    else:
        raw = list(map(_inflate, blobs))
        nbytes = np.fromiter(map(len, raw), np.int64, len(raw))
        k = nbytes // width
        bad = np.flatnonzero(nbytes % width)
    if bad.size:
        raise ValueError(f"record {int(bad[0])} does not hold whole {width}-byte elements")
    indptr = np.zeros(k.size + 1, dtype=np.int64)
    np.cumsum(k, out=indptr[1:])
    buf = np.frombuffer(b"".join(raw), dtype=np.uint8)
    planes = np.empty((int(indptr[-1]), width), dtype=np.uint8)
    base, step = _plane_offsets(indptr, width)
    for c, p in enumerate(layout.order.tolist()):
        planes[:, p] = buf[base + c * step]
    return planes, indptr


def encode_sparse(counts: sp.csr_matrix) -> list[bytes]:
    """The blobs of a sparse count matrix (n, W), W <= 65536: one per row."""
    counts = sp.csr_matrix(counts, copy=True)  # the caller's matrix stays as it was
    counts.eliminate_zeros()
    counts.sort_indices()
    indptr = counts.indptr.astype(np.int64)
    idx = counts.indices.astype(np.int64)
    delta = idx.copy()
    starts = indptr[:-1][np.diff(indptr) > 0]
    delta[1:] -= idx[:-1]
    delta[starts] = idx[starts]
    return encode_planes(SPARSE.pack([delta, counts.data]), indptr, SPARSE)


def decode_sparse(blobs: Sequence[bytes], dim: int) -> sp.csr_matrix:
    """Inverse of :func:`encode_sparse`: n blobs -> (n, dim) int64 csr (sorted indices)."""
    planes, indptr = decode_planes(blobs, SPARSE)
    delta, data = SPARSE.unpack(planes)
    csum = np.cumsum(delta, dtype=np.int64)
    k = np.diff(indptr)
    before = np.concatenate([[0], csum])[indptr[:-1]]
    idx = csum - np.repeat(before, k)
    first = np.zeros(idx.size, dtype=bool)
    first[indptr[:-1][k > 0]] = True
    if idx.size and (idx.max() >= dim or np.any(delta[~first] == 0)):
        raise ValueError(f"sparse blob holds an index outside 0..{dim - 1} or a repeated one")
    return sp.csr_matrix(
        (data.astype(np.int64), idx.astype(np.int32), indptr), shape=(len(blobs), dim)
    )


def encode_graph(batch: Any) -> list[bytes | None]:
    """The ``graph`` blobs of a batch (:class:`~semloc.database.arrays.PlaceArrays`), one
    per place (None: the place has no sizes):
    up as 3 float16 (NaN: unknown), then per object its two smaller sizes along the
    principal axes as fractions of the largest (uint8 in 1/255; the largest is twice the
    stored radius), raw-DEFLATEd."""
    out: list[bytes | None] = []
    ip = batch.obj_indptr
    for i in range(len(batch)):
        a, b = int(ip[i]), int(ip[i + 1])
        ext = None if batch.obj_extents is None else batch.obj_extents[a:b]
        if ext is None or np.isnan(ext).any():
            out.append(None)
            continue
        up = batch.ups[i] if batch.ups is not None else np.full(3, np.nan)
        big = np.maximum(ext[:, :1], 1e-9)
        frac = np.clip(np.round(ext[:, 1:] / big * 255), 0, 255).astype(np.uint8)
        raw = np.asarray(up, "<f2").tobytes() + frac.T.tobytes()  # plane by plane
        comp = zlib.compressobj(9, zlib.DEFLATED, -15)
        out.append(comp.compress(raw) + comp.flush())
    return out


def decode_graph(
    blob: bytes | None, radii: np.ndarray
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Inverse of :func:`encode_graph` for one place: (extents (M, 3) or None, up (3,)
    or None); ``radii``: the place's (M,) stored radii."""
    if blob is None:
        return None, None
    raw = _inflate(blob)
    m = len(radii)
    if len(raw) != 6 + 2 * m:
        raise ValueError(f"graph record of {len(raw)} bytes for {m} objects")
    up = np.frombuffer(raw[:6], "<f2").astype(np.float64)
    if np.isinf(up).any() or not (np.isnan(up).any() or np.abs(up).max() > 0):
        raise ValueError("graph record holds an infinite or zero up direction")
    frac = np.frombuffer(raw[6:], np.uint8).reshape(2, m).T / 255.0
    big = 2 * np.asarray(radii, dtype=np.float64)
    ext = np.column_stack([big, big * frac[:, 0], big * frac[:, 1]])
    return ext, (None if np.isnan(up).any() else up)


def encode_objects(batch: Any) -> list[bytes]:
    """The ``objects`` blobs of a batch, one per place (see the module doc)."""
    planes = OBJECTS.pack([batch.obj_words, batch.obj_centers, batch.obj_radii, batch.obj_points])
    return encode_planes(planes, batch.obj_indptr, OBJECTS)


def decode_objects(blobs: Sequence[bytes]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Inverse of :func:`encode_objects`: (indptr, [words, centers, radii, points])."""
    planes, indptr = decode_planes(blobs, OBJECTS)
    return indptr, OBJECTS.unpack(planes)


# ------------------------------------------------------------------ labelled clouds

_CLOUD_MAGIC = b"SLC1"
_CLOUD_HEADER = struct.Struct("<4sdI3q")  # magic, voxel, points, origin voxel (i, j, k)
_MAX_CLOUD_VOXEL = 10.0  # metres: a stored cloud's voxel is 4 cm; beyond this, damage
_MAX_CLOUD_COORD = 1e6  # metres from the origin, as the readers of clouds require
_SUBCELL = 8  # a point's place inside its voxel, per axis, in 1/8 of the voxel


def encode_cloud(points: np.ndarray, labels: np.ndarray, voxel: float) -> bytes:
    """One labelled cloud as a compact record: one point per occupied voxel of side
    ``voxel`` (the first in input order, as ICP reduces a cloud), its voxel as the gap to
    the previous one in raster order (8 byte planes, DEFLATEd: surfaces make the gaps
    small), its place inside the voxel in eighths per axis (so within voxel / 16 of the
    original) and its label (uint8).

    points: (N, 3) float, finite; labels: (N,) ints in 0..255. A rendered room at 4 cm
    takes about 20 KB (docs/benchmarks.md).
    """
    from ..geometry import voxel_indices

    points = np.asarray(points, dtype=np.float64)
    labels = np.asarray(labels).ravel()
    if points.ndim != 2 or points.shape[1:] != (3,) or len(labels) != len(points):
        raise ValueError(f"cloud: expected (N, 3) points and (N,) labels, found "
                         f"{points.shape} and {labels.shape}")  # fmt: skip
    if not voxel > 0:
        raise ValueError("cloud voxel must be > 0")
    if len(labels) and (labels.min() < 0 or labels.max() > 255):
        raise ValueError("cloud labels must lie in 0..255")
    keep = voxel_indices(points, voxel)
    p, lab = points[keep], labels[keep].astype(np.uint8)
    scaled = p / voxel
    ijk = np.floor(scaled).astype(np.int64)
    origin = ijk.min(axis=0) if len(ijk) else np.zeros(3, np.int64)
    ijk -= origin
    span = ijk.max(axis=0) + 1 if len(ijk) else np.ones(3, np.int64)
    key = (ijk[:, 0] * span[1] + ijk[:, 1]) * span[2] + ijk[:, 2]
    order = np.argsort(key, kind="stable")
    key, lab = key[order], lab[order]
    sub = np.clip(np.floor((scaled - np.floor(scaled))[order] * _SUBCELL), 0, _SUBCELL - 1)
    gaps = np.diff(key, prepend=0).astype("<u8")
    parts = [
        np.frombuffer(gaps.tobytes(), np.uint8).reshape(-1, 8).T.tobytes(),
        np.ascontiguousarray(sub.astype(np.uint8).T).tobytes(),
        lab.tobytes(),
    ]
    body = b"".join(struct.pack("<I", len(c)) + c for c in (zlib.compress(x, 9) for x in parts))
    head = _CLOUD_HEADER.pack(_CLOUD_MAGIC, voxel, len(p), *(int(v) for v in origin))
    return head + struct.pack("<3q", *(int(v) for v in span)) + body


def encode_cloud_within(
    points: np.ndarray, labels: np.ndarray, voxel: float, max_bytes: int, max_voxel: float = 0.32
) -> bytes:
    """:func:`encode_cloud` at ``voxel``, or at the smallest coarser voxel (up to
    ``max_voxel``) whose record fits ``max_bytes``: a record's size grows with the
    number of occupied voxels, about as ``1 / voxel^2`` on surfaces, so each retry scales
    the voxel by ``1.05 * sqrt(size / max_bytes)`` (at least 1.1x). A cloud that fits at
    ``voxel`` is encoded exactly as :func:`encode_cloud` does."""
    v = float(voxel)
    while True:
        blob = encode_cloud(points, labels, v)
        if len(blob) <= max_bytes or v >= max_voxel:
            return blob
        v = min(max_voxel, v * max(1.1, 1.05 * float(np.sqrt(len(blob) / max_bytes))))


def decode_cloud(blob: bytes) -> tuple[np.ndarray, np.ndarray, float]:
    """Inverse of :func:`encode_cloud`: (points (K, 3) float64 at the centres of their
    eighths, labels (K,) uint8, voxel). Raises ValueError on a damaged record."""
    blob = bytes(blob)
    if len(blob) < _CLOUD_HEADER.size + 24 or blob[:4] != _CLOUD_MAGIC:
        raise ValueError("not a cloud record")
    _, voxel, n, *origin = _CLOUD_HEADER.unpack_from(blob)
    span = np.array(struct.unpack_from("<3q", blob, _CLOUD_HEADER.size), np.int64)
    at = _CLOUD_HEADER.size + 24
    parts = []
    for _ in range(3):
        if at + 4 > len(blob):
            raise ValueError("truncated cloud record")
        (size,) = struct.unpack_from("<I", blob, at)
        parts.append(zlib.decompress(blob[at + 4 : at + 4 + size]))
        at += 4 + size
    if len(parts[0]) != 8 * n or len(parts[1]) != 3 * n or len(parts[2]) != n:
        raise ValueError("cloud record sizes disagree with its point count")
    # the header in Python integers (no int64 wrap-around): a voxel of at most 10 m, a
    # box of voxels inside +-1e6 m, keys that fit an int64
    extent = [abs(o) + int(c) for o, c in zip(origin, span.tolist())]
    ok = (
        0 < voxel <= _MAX_CLOUD_VOXEL and all(int(c) >= 1 for c in span.tolist())
        and max(extent) * voxel <= 2 * _MAX_CLOUD_COORD
        and int(span[0]) * int(span[1]) * int(span[2]) < 2**62
    )  # fmt: skip
    if not ok:
        raise ValueError("cloud record header out of range")
    gaps = np.frombuffer(parts[0], np.uint8).reshape(8, n).T.copy().view("<u8").ravel()
    if n and int(gaps.max()) >= 2**62:
        raise ValueError("cloud record key out of range")
    key = np.cumsum(gaps.astype(np.int64))
    if n and int(key[-1]) >= int(span[0]) * int(span[1]) * int(span[2]):
        raise ValueError("cloud record key out of range")
    k = np.column_stack([key // (span[1] * span[2]), (key // span[2]) % span[1], key % span[2]])
    sub = np.frombuffer(parts[1], np.uint8).reshape(3, n).T
    points = (k + np.asarray(origin) + (sub + 0.5) / _SUBCELL) * voxel
    return points, np.frombuffer(parts[2], np.uint8).copy(), float(voxel)


# ------------------------------------------------------------------ array containers

_ARRAYS_MAGIC = b"semloc-arrays/1\n"


def pack_arrays(arrays: dict[str, np.ndarray]) -> bytes:
    """Named arrays in one blob: the magic line, a little-endian uint64 header length, a
    JSON header ``[[name, dtype, shape, offset], ...]``, then each array's bytes (C order,
    each at an offset that is a multiple of 16). Unlike ``.npz`` (a zip with a CRC per
    member), :func:`unpack_arrays` reads it without a copy or a checksum pass."""
    import json

    entries, offset = [], 0
    arrays = {name: np.asarray(a, order="C") for name, a in arrays.items()}
    for name, a in arrays.items():
        entries.append([name, a.dtype.str, list(a.shape), offset])
        offset += -(-a.nbytes // 16) * 16
    header = json.dumps(entries).encode("utf-8")
    start = -(-(len(_ARRAYS_MAGIC) + 8 + len(header)) // 16) * 16
    out = bytearray(start + offset)
    out[: len(_ARRAYS_MAGIC)] = _ARRAYS_MAGIC
    out[len(_ARRAYS_MAGIC) : len(_ARRAYS_MAGIC) + 8] = struct.pack("<Q", len(header))
    out[len(_ARRAYS_MAGIC) + 8 : len(_ARRAYS_MAGIC) + 8 + len(header)] = header
    for (_, _, _, off), a in zip(entries, arrays.values()):
        raw = a.tobytes()
        out[start + off : start + off + len(raw)] = raw
    return bytes(out)


def unpack_arrays(blob: bytes) -> dict[str, np.ndarray]:
    """The arrays of :func:`pack_arrays` (read-only views into ``blob``); ValueError when
    the blob is not such a container or its header does not fit it."""
    import json

    m = len(_ARRAYS_MAGIC)
    if len(blob) < m + 8 or blob[:m] != _ARRAYS_MAGIC:
        raise ValueError("not a semloc array container")
    (hlen,) = struct.unpack("<Q", blob[m : m + 8])
    if hlen > len(blob) - m - 8:
        raise ValueError("array container header runs past its end")
    entries = json.loads(bytes(blob[m + 8 : m + 8 + hlen]).decode("utf-8"))
    start = -(-(m + 8 + hlen) // 16) * 16
    out: dict[str, np.ndarray] = {}
    if not isinstance(entries, list):
        raise ValueError("array container header is not a list")
    for e in entries:
        if not (isinstance(e, list) and len(e) == 4):
            raise ValueError("array container entry is not [name, dtype, shape, offset]")
        name, dtype, shape, off = e
        dt = np.dtype(dtype)
        if dt.hasobject or not all(isinstance(s, int) and s >= 0 for s in shape):
            raise ValueError(f"array {name!r}: bad dtype or shape")
        count = int(np.prod(shape, dtype=np.int64))
        if not isinstance(off, int) or off < 0 or start + off + count * dt.itemsize > len(blob):
            raise ValueError(f"array {name!r} runs past the end of its container")
        out[str(name)] = np.frombuffer(blob, dt, count, start + off).reshape(tuple(shape))
    return out
