"""Triangle meshes for synthetic scenes: a PLY reader and procedural objects.

- :class:`Mesh`: vertices (metres), triangles, per-vertex colour and a
  per-triangle *part label* (0 body, 1 handle), with the few geometric
  queries scene composition needs (extent, area-weighted centroid,
  volume centroid by the divergence theorem).
- :func:`read_ply`: binary little-endian or ASCII PLY (the YCB files in
  ``shared/ycb`` are ``float x, y, z`` + ``uchar red, green, blue`` vertices
  and ``list uchar int`` faces). O(V + F) with numpy structured dtypes when
  every face is a triangle; polygons are fan-triangulated.
- Procedural builders with exactly known dimensions. Every object is built
  in its *model frame*: z up, resting in a stable pose on the plane z = 0,
  the centre of its footprint on the z axis. Curved surfaces are tessellated
  so the chordal error stays below ``tol_m`` (default 0.05 mm), which keeps
  rendered points within 0.1 mm of the analytic surface:

  - simple: :func:`sphere`, :func:`box`, :func:`cylinder` (upright),
    :func:`lying_cylinder`, :func:`ellipsoid`;
  - handle objects (parts labelled 0 body / 1 handle): :func:`mug`,
    :func:`pan`, :func:`pitcher`, :func:`hammer`, :func:`spoon`,
    :func:`fork`, :func:`knife`, :func:`screwdriver`, :func:`drill`.

  The building blocks are surfaces of revolution (:func:`revolve`), boxes and
  tubes swept along a path (:func:`sweep`); parts may interpenetrate, which a
  ray caster does not mind. Meshes are rendered two-sided, so orientation
  only matters for :meth:`Mesh.volume_centroid` (sign-invariant anyway).

Degenerate cases: a PLY without faces, with indices out of range, non-finite
vertices, or an implausible size (extent > 2 m: a mesh in millimetres)
raises :class:`~pointgrasp.synth.errors.SynthError`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pointgrasp.synth.errors import SynthError

__all__ = [
    "BODY",
    "HANDLE",
    "PROCEDURAL_HANDLE",
    "PROCEDURAL_SIMPLE",
    "AnalyticFootprint",
    "Mesh",
    "ObjectModel",
    "box",
    "concat",
    "cylinder",
    "drill",
    "ellipsoid",
    "fork",
    "hammer",
    "knife",
    "lying_cylinder",
    "make_procedural",
    "mug",
    "pan",
    "pitcher",
    "read_ply",
    "revolve",
    "screwdriver",
    "sphere",
    "spoon",
    "sweep",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

#: Part label of body triangles.
BODY = 0
#: Part label of handle triangles.
HANDLE = 1
#: Default chordal tolerance of procedural tessellation, metres.
DEFAULT_TOL_M = 5e-5
#: Meshes larger than this along any axis are rejected as implausible
#: (almost always a mesh in millimetres read as metres).
MAX_EXTENT_M = 2.0
#: ... and smaller than this (a mesh in kilometres, or a degenerate one).
MIN_EXTENT_M = 1e-3


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh with per-vertex colour and per-triangle part labels.

    ``vertices_m`` (N, 3) float32 metres; ``triangles`` (T, 3) uint32;
    ``vertex_colors`` (N, 3) float32 linear RGB in [0, 1]; ``part_labels``
    (T,) uint8 (:data:`BODY` or :data:`HANDLE`).
    """

    name: str
    vertices_m: F32
    triangles: npt.NDArray[np.uint32]
    vertex_colors: F32
    part_labels: npt.NDArray[np.uint8]

    def __post_init__(self) -> None:
        v, t = self.vertices_m, self.triangles
        if v.ndim != 2 or v.shape[1] != 3 or v.dtype != np.float32:
            raise SynthError(
                f"mesh {self.name!r}: vertices must be (N, 3) float32, got {v.dtype} {v.shape}"
            )
        if t.ndim != 2 or t.shape[1] != 3 or t.dtype != np.uint32:
            raise SynthError(
                f"mesh {self.name!r}: triangles must be (T, 3) uint32, got {t.dtype} {t.shape}"
            )
        if len(t) == 0:
            raise SynthError(f"mesh {self.name!r} has no triangles")
        if not np.isfinite(v).all():
            raise SynthError(f"mesh {self.name!r} has non-finite vertices")
        if int(t.max()) >= len(v):
            raise SynthError(
                f"mesh {self.name!r}: a triangle indexes vertex {int(t.max())} of {len(v)}"
            )
        if self.vertex_colors.shape != v.shape:
            raise SynthError(
                f"mesh {self.name!r}: vertex_colors must be (N, 3), got {self.vertex_colors.shape}"
            )
        if self.part_labels.shape != (len(t),):
            raise SynthError(
                f"mesh {self.name!r}: part_labels must be (T,), got {self.part_labels.shape}"
            )

    @property
    def extent_m(self) -> F64:
        """Size of the axis-aligned bounding box, (3,) metres."""
        v = self.vertices_m.astype(np.float64)
        return np.asarray(v.max(axis=0) - v.min(axis=0))

    @property
    def triangle_count(self) -> int:
        return len(self.triangles)

    def corners(self) -> tuple[F64, F64, F64]:
        """The three vertices of every triangle, each (T, 3) float64."""
        v = self.vertices_m.astype(np.float64)
        t = self.triangles
        return v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]

    def triangle_areas(self) -> F64:
        a, b, c = self.corners()
        return np.asarray(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1))

    def triangle_centroids(self) -> F64:
        a, b, c = self.corners()
        return np.asarray((a + b + c) / 3.0)

    def surface_centroid(self) -> F64:
        """Area-weighted centroid of the surface, (3,) metres."""
        w = self.triangle_areas()
        return np.asarray(
            (self.triangle_centroids() * w[:, None]).sum(axis=0) / max(w.sum(), 1e-300)
        )

    def volume_centroid(self) -> F64:
        """Centroid of the enclosed volume (divergence theorem over signed
        tetrahedra from the surface centroid); the surface centroid when the
        mesh encloses no volume (open or flat)."""
        ref = self.surface_centroid()
        a, b, c = (x - ref for x in self.corners())
        vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
        total = vol.sum()
        if abs(total) < 1e-12:
            return ref
        return np.asarray(ref + ((a + b + c) / 4.0 * vol[:, None]).sum(axis=0) / total)

    def transformed(self, matrix: npt.ArrayLike) -> Mesh:
        """The mesh with vertices mapped by a 4x4 rigid transform."""
        m = np.asarray(matrix, dtype=np.float64)
        v = self.vertices_m.astype(np.float64) @ m[:3, :3].T + m[:3, 3]
        return Mesh(
            self.name, v.astype(np.float32), self.triangles, self.vertex_colors, self.part_labels
        )

    def translated(self, offset_m: npt.ArrayLike) -> Mesh:
        v = self.vertices_m.astype(np.float64) + np.asarray(offset_m, dtype=np.float64)
        return Mesh(
            self.name, v.astype(np.float32), self.triangles, self.vertex_colors, self.part_labels
        )

    def with_part_labels(self, labels: npt.ArrayLike) -> Mesh:
        lab = np.asarray(labels, dtype=np.uint8)
        return Mesh(self.name, self.vertices_m, self.triangles, self.vertex_colors, lab)

    def part(self, label: int) -> Mesh | None:
        """The triangles with part label ``label`` (all vertices kept), or None."""
        keep = self.part_labels == label
        if not keep.any():
            return None
        return Mesh(
            self.name,
            self.vertices_m,
            self.triangles[keep],
            self.vertex_colors,
            self.part_labels[keep],
        )

    def check_plausible(self, *, source: str = "", max_extent_m: float = MAX_EXTENT_M) -> None:
        """Raise :class:`SynthError` for a mesh too large or too small to be a
        tabletop object in metres."""
        ext = self.extent_m
        where = f" ({source})" if source else ""
        if ext.max() > max_extent_m:
            raise SynthError(
                f"mesh {self.name!r}{where} is {ext.max():.3g} m across (> {max_extent_m} m): "
                "implausible for a tabletop object; is it in millimetres? Meshes must be in metres"
            )
        if ext.max() < MIN_EXTENT_M:
            raise SynthError(
                f"mesh {self.name!r}{where} is only {ext.max():.3g} m across: degenerate or not in metres"
            )


def concat(name: str, parts: Sequence[Mesh]) -> Mesh:
    """Merge meshes into one (vertex indices offset, labels kept)."""
    if not parts:
        raise SynthError(f"mesh {name!r}: nothing to merge")
    offsets = np.cumsum([0] + [len(p.vertices_m) for p in parts[:-1]])
    return Mesh(
        name,
        np.concatenate([p.vertices_m for p in parts]),
        np.concatenate([p.triangles + np.uint32(o) for p, o in zip(parts, offsets)]).astype(
            np.uint32
        ),
        np.concatenate([p.vertex_colors for p in parts]),
        np.concatenate([p.part_labels for p in parts]),
    )


def _mesh(
    name: str, vertices: npt.ArrayLike, triangles: npt.ArrayLike, color: Sequence[float], label: int
) -> Mesh:
    v = np.asarray(vertices, dtype=np.float32)
    t = np.asarray(triangles, dtype=np.uint32)
    colors = np.broadcast_to(np.asarray(color, dtype=np.float32), v.shape).copy()
    return Mesh(name, v, t, colors, np.full(len(t), label, dtype=np.uint8))


# --------------------------------------------------------------------------- PLY

_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


@dataclass
class _Element:
    name: str
    count: int
    props: list[tuple[str, str, str | None]] = field(
        default_factory=list
    )  # (name, type, list count type)


def _parse_header(f: Any, path: Path) -> tuple[str, list[_Element]]:
    if f.readline().strip() != b"ply":
        raise SynthError(f"{path}: not a PLY file (no 'ply' magic)")
    fmt = ""
    elements: list[_Element] = []
    while True:
        raw = f.readline()
        if not raw:
            raise SynthError(f"{path}: truncated PLY header (no end_header)")
        words = raw.decode("ascii", "replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            elements.append(_Element(words[1], int(words[2])))
        elif words[0] == "property":
            if not elements:
                raise SynthError(f"{path}: property before any element")
            if words[1] == "list":
                elements[-1].props.append((words[4], words[3], words[2]))
            else:
                elements[-1].props.append((words[2], words[1], None))
        elif words[0] == "end_header":
            break
    if fmt not in ("binary_little_endian", "ascii"):
        raise SynthError(f"{path}: unsupported PLY format {fmt!r} (binary_little_endian or ascii)")
    for e in elements:
        for _, t, ct in e.props:
            if t not in _PLY_TYPES or (ct is not None and ct not in _PLY_TYPES):
                raise SynthError(f"{path}: unsupported PLY property type in element {e.name!r}")
    return fmt, elements


def _read_binary_element(f: Any, e: _Element, path: Path) -> dict[str, Any]:
    lists = [p for p in e.props if p[2] is not None]
    if not lists:
        dt = np.dtype([(n, "<" + _PLY_TYPES[t]) for n, t, _ in e.props])
        buf = f.read(dt.itemsize * e.count)
        if len(buf) != dt.itemsize * e.count:
            raise SynthError(f"{path}: truncated {e.name!r} data")
        arr = np.frombuffer(buf, dtype=dt)
        return {n: arr[n] for n, _, _ in e.props}
    if len(e.props) == 1:
        name, t, ct = e.props[0]
        assert ct is not None
        # Fast path: every list has three entries (a triangle mesh).
        dt = np.dtype([("n", "<" + _PLY_TYPES[ct]), ("idx", "<" + _PLY_TYPES[t], (3,))])
        start = f.tell()
        buf = f.read(dt.itemsize * e.count)
        if len(buf) == dt.itemsize * e.count:
            arr = np.frombuffer(buf, dtype=dt)
            if (arr["n"] == 3).all():
                return {name: arr["idx"].astype(np.int64)}
        f.seek(start)
        ctype, itype = np.dtype("<" + _PLY_TYPES[ct]), np.dtype("<" + _PLY_TYPES[t])
        rows = []
        for _ in range(e.count):
            nb = f.read(ctype.itemsize)
            if len(nb) != ctype.itemsize:
                raise SynthError(f"{path}: truncated {e.name!r} data")
            k = int(np.frombuffer(nb, ctype)[0])
            rb = f.read(itype.itemsize * k)
            if len(rb) != itype.itemsize * k:
                raise SynthError(f"{path}: truncated {e.name!r} data")
            rows.append(np.frombuffer(rb, itype).astype(np.int64))
        return {name: rows}
    raise SynthError(f"{path}: element {e.name!r} mixes list and scalar properties (unsupported)")


def _read_ascii_element(lines: Any, e: _Element, path: Path) -> dict[str, Any]:
    """One element of an ASCII PLY; scalar properties come back as arrays of
    their declared type (as from a binary file), so ``uchar`` colours are
    recognised as 0-255 integers."""
    out: dict[str, list[Any]] = {n: [] for n, _, _ in e.props}
    for _ in range(e.count):
        raw = next(lines, None)
        if raw is None:
            raise SynthError(f"{path}: truncated {e.name!r} data")
        words = raw.split()
        pos = 0
        for n, t, ct in e.props:
            if ct is None:
                # int() for integer types: a "200.5" in a uchar column is a
                # malformed file (ValueError -> SynthError), not a colour.
                out[n].append(int(words[pos]) if _PLY_TYPES[t][0] in "iu" else float(words[pos]))
                pos += 1
            else:
                k = int(words[pos])
                out[n].append(
                    np.array([int(w) for w in words[pos + 1 : pos + 1 + k]], dtype=np.int64)
                )
                pos += 1 + k
    arrays: dict[str, Any] = {}
    for n, t, ct in e.props:
        if ct is not None:
            arrays[n] = out[n]
            continue
        dtype = np.dtype(_PLY_TYPES[t])
        if dtype.kind in "iu" and out[n]:
            info = np.iinfo(dtype)
            if min(out[n]) < info.min or max(out[n]) > info.max:
                raise SynthError(f"{path}: {e.name!r} property {n!r} out of range for {t}")
        arrays[n] = np.asarray(out[n], dtype=dtype)
    return arrays


def _triangulate(faces: Any, path: Path) -> npt.NDArray[np.int64]:
    if isinstance(faces, np.ndarray):
        return faces
    tris: list[list[int]] = []
    for f in faces:
        if len(f) < 3:
            raise SynthError(f"{path}: a face has fewer than 3 vertices")
        tris.extend([f[0], f[i], f[i + 1]] for i in range(1, len(f) - 1))
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def read_ply(path: str | os.PathLike[str], *, name: str | None = None, check: bool = True) -> Mesh:
    """Read a PLY triangle mesh (metres). Vertex colours from ``red, green,
    blue`` (uchar 0-255 or float 0-1) if present, else mid grey; all part
    labels :data:`BODY`.

    Raises :class:`SynthError` for a missing or malformed file and, with
    ``check``, for an implausible size (see :meth:`Mesh.check_plausible`).
    """
    p = Path(path)
    if not p.is_file():
        raise SynthError(f"mesh file not found: {p}")
    try:
        with open(p, "rb") as f:
            fmt, elements = _parse_header(f, p)
            data: dict[str, dict[str, Any]] = {}
            if fmt == "ascii":
                lines = iter(f.read().decode("ascii", "replace").splitlines())
                for e in elements:
                    data[e.name] = _read_ascii_element(lines, e, p)
            else:
                for e in elements:
                    data[e.name] = _read_binary_element(f, e, p)
    except (OSError, ValueError, IndexError) as e:
        if isinstance(e, SynthError):
            raise
        raise SynthError(f"{p}: cannot read PLY ({e})") from e
    vert = data.get("vertex")
    face = data.get("face")
    if vert is None or not all(k in vert for k in "xyz"):
        raise SynthError(f"{p}: no vertex element with x, y, z")
    if face is None or not face:
        raise SynthError(f"{p}: no face element (a point cloud, not a mesh)")
    faces_raw = face.get("vertex_indices", face.get("vertex_index", next(iter(face.values()))))
    tris = _triangulate(faces_raw, p)
    v = np.stack([np.asarray(vert[k], dtype=np.float32) for k in "xyz"], axis=1)
    if len(tris) == 0:
        raise SynthError(f"{p}: the mesh has no faces")
    if tris.min() < 0 or tris.max() >= len(v):
        raise SynthError(f"{p}: face indices out of range (0..{len(v) - 1})")
    if all(k in vert for k in ("red", "green", "blue")):
        rgb = np.stack(
            [np.asarray(vert[k], dtype=np.float32) for k in ("red", "green", "blue")], axis=1
        )
        if np.asarray(vert["red"]).dtype.kind in "ui":
            rgb /= 255.0
    else:
        rgb = np.full(v.shape, 0.5, dtype=np.float32)
    mesh = Mesh(
        name or p.stem,
        np.ascontiguousarray(v),
        tris.astype(np.uint32),
        np.ascontiguousarray(rgb),
        np.zeros(len(tris), np.uint8),
    )
    if check:
        mesh.check_plausible(source=str(p))
    return mesh


# --------------------------------------------------------------------------- building blocks


def segments_for(radius_m: float, tol_m: float = DEFAULT_TOL_M, minimum: int = 12) -> int:
    """Polygon sides so a circle of ``radius_m`` deviates by < ``tol_m``."""
    if radius_m <= tol_m:
        return minimum
    return max(minimum, math.ceil(math.pi / math.acos(1.0 - tol_m / radius_m)))


def revolve(
    name: str,
    profile_rz: npt.ArrayLike,
    *,
    segments: int,
    color: Sequence[float],
    label: int = BODY,
) -> Mesh:
    """Surface of revolution about the z axis of a profile of (r, z) points
    (metres). A point with r = 0 becomes a single pole vertex, so a profile
    from the axis back to the axis is closed (watertight)."""
    prof = np.asarray(profile_rz, dtype=np.float64)
    if prof.ndim != 2 or prof.shape[1] != 2 or len(prof) < 2:
        raise SynthError(f"{name}: profile must be (K >= 2, 2) (r, z) points")
    if (prof[:, 0] < 0).any():
        raise SynthError(f"{name}: profile radii must be >= 0")
    ang = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    ring_start = []
    verts: list[F64] = []
    n = 0
    for r, z in prof:
        ring_start.append(n)
        if r == 0.0:
            verts.append(np.array([[0.0, 0.0, z]]))
            n += 1
        else:
            verts.append(np.stack([r * np.cos(ang), r * np.sin(ang), np.full(segments, z)], axis=1))
            n += segments
    tris: list[npt.NDArray[np.int64]] = []
    j = np.arange(segments)
    jn = (j + 1) % segments
    for k in range(len(prof) - 1):
        a0, a1 = ring_start[k], ring_start[k + 1]
        pole0, pole1 = prof[k, 0] == 0.0, prof[k + 1, 0] == 0.0
        if pole0 and pole1:
            continue
        if pole0:
            tris.append(np.stack([np.full(segments, a0), a1 + jn, a1 + j], axis=1))
        elif pole1:
            tris.append(np.stack([a0 + j, a0 + jn, np.full(segments, a1)], axis=1))
        else:
            tris.append(np.stack([a0 + j, a0 + jn, a1 + jn], axis=1))
            tris.append(np.stack([a0 + j, a1 + jn, a1 + j], axis=1))
    return _mesh(name, np.concatenate(verts), np.concatenate(tris), color, label)


def box_mesh(
    name: str,
    size_m: Sequence[float],
    *,
    center_m: Sequence[float] = (0.0, 0.0, 0.0),
    rotation: npt.ArrayLike | None = None,
    color: Sequence[float],
    label: int = BODY,
) -> Mesh:
    """An axis-aligned box (optionally rotated about its centre)."""
    s = np.asarray(size_m, dtype=np.float64) / 2.0
    corners = (
        np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
        * s
    )
    if rotation is not None:
        corners = corners @ np.asarray(rotation, dtype=np.float64).T
    corners += np.asarray(center_m, dtype=np.float64)
    # Corner index = 4 x + 2 y + z with x, y, z in {0, 1}.
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return _mesh(name, corners, tris, color, label)


def _frames_along(path: F64) -> tuple[F64, F64, F64]:
    """Tangents and parallel-transported normals / binormals along a path."""
    d = np.gradient(path, axis=0)
    t = d / np.linalg.norm(d, axis=1, keepdims=True)
    ref = np.array([0.0, 0.0, 1.0]) if abs(t[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n0 = np.cross(ref, t[0])
    n0 /= np.linalg.norm(n0)
    normals = [n0]
    for k in range(1, len(path)):
        nk = normals[-1] - t[k] * (normals[-1] @ t[k])
        nk /= np.linalg.norm(nk)
        normals.append(nk)
    n = np.array(normals)
    return t, n, np.cross(t, n)


def sweep(
    name: str,
    path_m: npt.ArrayLike,
    half_widths_m: tuple[float, float] | npt.ArrayLike,
    *,
    sides: int,
    color: Sequence[float],
    label: int = BODY,
    up_hint: Sequence[float] | None = None,
) -> Mesh:
    """A tube with an elliptical cross-section swept along a path (K, 3),
    capped at both ends. ``half_widths_m`` is ``(a, b)`` or (K, 2) per path
    point: ``a`` along the section's first axis, ``b`` along the second.
    With ``up_hint`` the second axis is the hint made perpendicular to the
    path (e.g. z for flat handles lying on a table); otherwise the frame is
    parallel-transported."""
    path = np.asarray(path_m, dtype=np.float64)
    k = len(path)
    hw = np.broadcast_to(np.asarray(half_widths_m, dtype=np.float64), (k, 2))
    t, n, b = _frames_along(path)
    if up_hint is not None:
        up = np.asarray(up_hint, dtype=np.float64)
        b = up - t * (t @ up)[:, None]
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        n = np.cross(b, t)
    ang = np.linspace(0.0, 2.0 * math.pi, sides, endpoint=False)
    ring = (
        path[:, None, :]
        + (hw[:, 0, None] * np.cos(ang))[:, :, None] * n[:, None, :]
        + (hw[:, 1, None] * np.sin(ang))[:, :, None] * b[:, None, :]
    ).reshape(-1, 3)
    verts = np.concatenate([ring, path[:1], path[-1:]])
    j = np.arange(sides)
    jn = (j + 1) % sides
    tris = []
    for r in range(k - 1):
        a0, a1 = r * sides, (r + 1) * sides
        tris.append(np.stack([a0 + j, a0 + jn, a1 + jn], axis=1))
        tris.append(np.stack([a0 + j, a1 + jn, a1 + j], axis=1))
    c0, c1 = k * sides, k * sides + 1
    tris.append(np.stack([np.full(sides, c0), jn, j], axis=1))
    tris.append(np.stack([(k - 1) * sides + j, (k - 1) * sides + jn, np.full(sides, c1)], axis=1))
    return _mesh(name, verts, np.concatenate(tris), color, label)


def _arc(
    center: Sequence[float], radius: float, a0: float, a1: float, n: int, plane: str = "xz"
) -> F64:
    """Points of a circular arc in the x-z (or y-z) plane."""
    a = np.linspace(a0, a1, n)
    c = np.asarray(center, dtype=np.float64)
    if plane == "xz":
        return np.stack(
            [c[0] + radius * np.cos(a), np.full(n, c[1]), c[2] + radius * np.sin(a)], axis=1
        )
    return np.stack(
        [np.full(n, c[0]), c[1] + radius * np.cos(a), c[2] + radius * np.sin(a)], axis=1
    )


# --------------------------------------------------------------------------- objects


@dataclass(frozen=True)
class AnalyticFootprint:
    """Exact footprint facts of a simple procedural shape, model frame.

    ``axes_xy``: the two principal axes of the footprint (unit, in the
    table plane, major first); ``widths_m``: the object's width along each
    through its centre (what a two-finger grasp must open to);
    ``height_m``: top of the object above the table; ``symmetric``: the
    footprint is a disc, so any horizontal axis is principal."""

    axes_xy: tuple[tuple[float, float], tuple[float, float]]
    widths_m: tuple[float, float]
    height_m: float
    symmetric: bool = False


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """An object ready to place: its mesh in the model frame (z up, resting
    stably on z = 0, footprint centred on the z axis) and metadata.

    ``source`` is ``"ycb"`` or ``"procedural"``; ``category`` ``"simple"`` or
    ``"handle"``; ``params`` the procedural dimensions (metres) or the YCB
    file; ``analytic`` the exact footprint of simple procedural shapes.
    ``lying_poses`` are extra stable resting rotations (3x3, applied before
    the yaw) a scene may choose instead of the model pose."""

    name: str
    source: str
    category: str
    mesh: Mesh
    params: dict[str, Any]
    analytic: AnalyticFootprint | None = None
    lying_poses: tuple[F64, ...] = ()


_X = ((1.0, 0.0), (0.0, 1.0))


def sphere(
    radius_m: float, *, color: Sequence[float] = (0.8, 0.3, 0.2), tol_m: float = DEFAULT_TOL_M
) -> ObjectModel:
    """A sphere resting on the table (centre at z = r)."""
    _positive(radius_m=radius_m)
    # A UV-sphere quad bows in along both directions: half the tolerance each.
    n = segments_for(radius_m, tol_m / 2.0)
    rings = max(6, n // 2)
    th = np.linspace(-math.pi / 2, math.pi / 2, rings + 1)
    prof = np.stack([radius_m * np.cos(th), radius_m + radius_m * np.sin(th)], axis=1)
    prof[0, 0] = prof[-1, 0] = 0.0
    mesh = revolve("sphere", prof, segments=n, color=color)
    d = 2.0 * radius_m
    return ObjectModel(
        "sphere",
        "procedural",
        "simple",
        mesh,
        {"radius_m": radius_m},
        AnalyticFootprint(_X, (d, d), d, True),
    )


def ellipsoid(
    semi_axes_m: Sequence[float],
    *,
    color: Sequence[float] = (0.9, 0.7, 0.2),
    tol_m: float = DEFAULT_TOL_M,
) -> ObjectModel:
    """An ellipsoid with semi-axes (a, b, c) along model x, y, z, resting on
    its lowest point (stable when c is the smallest; the scene sorts them)."""
    a, b, c = (float(s) for s in semi_axes_m)
    _positive(a=a, b=b, c=c)
    base = sphere(1.0, tol_m=tol_m / max(a, b, c), color=color).mesh
    v = (base.vertices_m.astype(np.float64) - [0, 0, 1.0]) * [a, b, c] + [0, 0, c]
    mesh = Mesh(
        "ellipsoid", v.astype(np.float32), base.triangles, base.vertex_colors, base.part_labels
    )
    axes, widths = (_X, (2 * a, 2 * b)) if a >= b else (((0.0, 1.0), (-1.0, 0.0)), (2 * b, 2 * a))
    return ObjectModel(
        "ellipsoid",
        "procedural",
        "simple",
        mesh,
        {"semi_axes_m": [a, b, c]},
        AnalyticFootprint(axes, widths, 2 * c, math.isclose(a, b)),
    )


def box(size_m: Sequence[float], *, color: Sequence[float] = (0.2, 0.4, 0.8)) -> ObjectModel:
    """A box (sx, sy, sz) standing on the table, sides along model x, y."""
    sx, sy, sz = (float(s) for s in size_m)
    _positive(sx=sx, sy=sy, sz=sz)
    mesh = box_mesh("box", (sx, sy, sz), center_m=(0, 0, sz / 2), color=color)
    axes, widths = (_X, (sx, sy)) if sx >= sy else (((0.0, 1.0), (-1.0, 0.0)), (sy, sx))
    return ObjectModel(
        "box",
        "procedural",
        "simple",
        mesh,
        {"size_m": [sx, sy, sz]},
        AnalyticFootprint(axes, widths, sz, math.isclose(sx, sy)),
    )


def cylinder(
    radius_m: float,
    height_m: float,
    *,
    color: Sequence[float] = (0.3, 0.7, 0.3),
    tol_m: float = DEFAULT_TOL_M,
) -> ObjectModel:
    """An upright cylinder (a can) standing on the table."""
    _positive(radius_m=radius_m, height_m=height_m)
    prof = [(0.0, 0.0), (radius_m, 0.0), (radius_m, height_m), (0.0, height_m)]
    mesh = revolve("cylinder", prof, segments=segments_for(radius_m, tol_m), color=color)
    d = 2.0 * radius_m
    return ObjectModel(
        "cylinder",
        "procedural",
        "simple",
        mesh,
        {"radius_m": radius_m, "height_m": height_m},
        AnalyticFootprint(_X, (d, d), height_m, True),
    )


def lying_cylinder(
    radius_m: float,
    length_m: float,
    *,
    color: Sequence[float] = (0.7, 0.3, 0.6),
    tol_m: float = DEFAULT_TOL_M,
) -> ObjectModel:
    """A cylinder lying on its side, axis along model x."""
    _positive(radius_m=radius_m, length_m=length_m)
    prof = [
        (0.0, -length_m / 2),
        (radius_m, -length_m / 2),
        (radius_m, length_m / 2),
        (0.0, length_m / 2),
    ]
    up = revolve("lying_cylinder", prof, segments=segments_for(radius_m, tol_m), color=color)
    # Model z (the revolve axis) -> x; then lift so it rests on z = 0.
    rot = np.array(
        [[0.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, radius_m], [0, 0, 0, 1.0]]
    )
    mesh = up.transformed(rot)
    axes, widths = (
        (_X, (length_m, 2 * radius_m))
        if length_m >= 2 * radius_m
        else (((0.0, 1.0), (-1.0, 0.0)), (2 * radius_m, length_m))
    )
    return ObjectModel(
        "lying_cylinder",
        "procedural",
        "simple",
        mesh,
        {"radius_m": radius_m, "length_m": length_m},
        AnalyticFootprint(axes, widths, 2 * radius_m),
    )


def _positive(**values: float) -> None:
    for k, v in values.items():
        if not (math.isfinite(v) and v > 0):
            raise SynthError(f"{k} must be finite and > 0, got {v}")


def _hollow_vessel(
    name: str,
    radius_m: float,
    height_m: float,
    wall_m: float,
    flare_m: float,
    tol_m: float,
    color: Sequence[float],
) -> Mesh:
    """An open-topped vessel: outer wall, rim, inner wall and inner floor."""
    top_r = radius_m + flare_m
    prof = [
        (0.0, 0.0),
        (radius_m, 0.0),
        (top_r, height_m),
        (top_r - wall_m, height_m),
        (radius_m - wall_m, wall_m),
        (0.0, wall_m),
    ]
    return revolve(name, prof, segments=segments_for(top_r, tol_m), color=color)


def mug(
    radius_m: float = 0.04,
    height_m: float = 0.095,
    *,
    handle_reach_m: float = 0.032,
    handle_thickness_m: float = 0.011,
    color: Sequence[float] = (0.85, 0.85, 0.82),
    tol_m: float = DEFAULT_TOL_M,
) -> ObjectModel:
    """A mug: hollow cylinder with a C-shaped handle on +x."""
    _positive(
        radius_m=radius_m,
        height_m=height_m,
        handle_reach_m=handle_reach_m,
        handle_thickness_m=handle_thickness_m,
    )
    wall = 0.005
    body = _hollow_vessel("mug", radius_m, height_m, wall, 0.0, tol_m, color)
    r_h = handle_thickness_m / 2
    # A half-ellipse from the upper to the lower attachment, ends buried in the wall.
    a = np.linspace(math.pi / 2, -math.pi / 2, 40)
    zc, zr = 0.55 * height_m, 0.3 * height_m
    path = np.stack(
        [radius_m - wall / 2 + handle_reach_m * np.cos(a), np.zeros_like(a), zc + zr * np.sin(a)],
        axis=1,
    )
    handle = sweep(
        "mug", path, (r_h, r_h), sides=segments_for(r_h, tol_m), color=color, label=HANDLE
    )
    params = {
        "radius_m": radius_m,
        "height_m": height_m,
        "handle_reach_m": handle_reach_m,
        "handle_thickness_m": handle_thickness_m,
    }
    return ObjectModel(
        "mug", "procedural", "handle", _centre_footprint(concat("mug", [body, handle])), params
    )


def pitcher(
    radius_m: float = 0.065,
    height_m: float = 0.2,
    *,
    handle_reach_m: float = 0.05,
    handle_thickness_m: float = 0.018,
    color: Sequence[float] = (0.25, 0.45, 0.75),
    tol_m: float = DEFAULT_TOL_M,
) -> ObjectModel:
    """A pitcher: tall open vessel, slightly flared, with a D-shaped handle on +x."""
    _positive(
        radius_m=radius_m,
        height_m=height_m,
        handle_reach_m=handle_reach_m,
        handle_thickness_m=handle_thickness_m,
    )
    wall = 0.004
    body = _hollow_vessel("pitcher", radius_m, height_m, wall, 0.012, tol_m, color)
    r_h = handle_thickness_m / 2
    z_top, z_bot = 0.85 * height_m, 0.25 * height_m

    # Out from the wall near the top, down, and back into the wall lower down.
    def rim(z: float) -> float:
        # Centre line of the flared wall at height z.
        return radius_m + 0.012 * z / height_m - wall / 2

    top = _arc((rim(z_top) + 0.02, 0.0, z_top - 0.02), 0.02, math.pi, math.pi / 2, 8)
    drop = np.stack(
        [
            np.full(10, rim(z_top) + handle_reach_m),
            np.zeros(10),
            np.linspace(z_top, z_bot + 0.03, 10),
        ],
        axis=1,
    )
    out = np.array(
        [
            [rim(z_top) + 0.02 + t * (handle_reach_m - 0.02), 0.0, z_top]
            for t in np.linspace(0.1, 0.9, 6)
        ]
    )
    bot = _arc((rim(z_top) + handle_reach_m - 0.03, 0.0, z_bot + 0.03), 0.03, 0.0, -math.pi / 2, 8)
    back = np.array(
        [[rim(z_bot) + t * (handle_reach_m - 0.03), 0.0, z_bot] for t in np.linspace(0.9, -0.1, 6)]
    )
    path = np.concatenate([top[:-1], out, drop[1:-1], bot, back[1:]])
    handle = sweep(
        "pitcher",
        path,
        (r_h * 1.3, r_h * 0.7),
        sides=segments_for(r_h, tol_m),
        color=color,
        label=HANDLE,
        up_hint=(0, 1, 0),
    )
    params = {
        "radius_m": radius_m,
        "height_m": height_m,
        "handle_reach_m": handle_reach_m,
        "handle_thickness_m": handle_thickness_m,
    }
    return ObjectModel(
        "pitcher",
        "procedural",
        "handle",
        _centre_footprint(concat("pitcher", [body, handle])),
        params,
    )


def pan(
    radius_m: float = 0.11,
    depth_m: float = 0.04,
    *,
    handle_length_m: float = 0.18,
    handle_width_m: float = 0.028,
    handle_thickness_m: float = 0.012,
    color: Sequence[float] = (0.18, 0.18, 0.2),
    handle_color: Sequence[float] = (0.08, 0.06, 0.05),
    tol_m: float = DEFAULT_TOL_M,
) -> ObjectModel:
    """A frying pan: shallow flared disc with a long flat bar handle on +x."""
    _positive(
        radius_m=radius_m,
        depth_m=depth_m,
        handle_length_m=handle_length_m,
        handle_width_m=handle_width_m,
        handle_thickness_m=handle_thickness_m,
    )
    flare = 0.015
    body = _hollow_vessel("pan", radius_m, depth_m, 0.004, flare, tol_m, color)
    # The bar starts inside the rim and rises slightly, as pan handles do.
    x0 = radius_m + flare - 0.01
    path = np.array(
        [
            [x0 + t * handle_length_m, 0.0, depth_m * 0.75 + 0.12 * t * handle_length_m]
            for t in np.linspace(0, 1, 12)
        ]
    )
    handle = sweep(
        "pan",
        path,
        (handle_width_m / 2, handle_thickness_m / 2),
        sides=segments_for(handle_width_m / 2, tol_m),
        color=handle_color,
        label=HANDLE,
        up_hint=(0, 0, 1),
    )
    params = {
        "radius_m": radius_m,
        "depth_m": depth_m,
        "handle_length_m": handle_length_m,
        "handle_width_m": handle_width_m,
        "handle_thickness_m": handle_thickness_m,
    }
    return ObjectModel(
        "pan", "procedural", "handle", _centre_footprint(concat("pan", [body, handle])), params
    )


def hammer(
    handle_length_m: float = 0.27,
    *,
    handle_width_m: float = 0.03,
    handle_thickness_m: float = 0.022,
    head_length_m: float = 0.11,
    head_size_m: float = 0.028,
    color: Sequence[float] = (0.55, 0.55, 0.58),
    handle_color: Sequence[float] = (0.65, 0.42, 0.2),
    tol_m: float = DEFAULT_TOL_M,
) -> ObjectModel:
    """A hammer lying flat: a steel head across the end of a handle whose far
    end rests on the table."""
    _positive(
        handle_length_m=handle_length_m,
        handle_width_m=handle_width_m,
        head_length_m=head_length_m,
        head_size_m=head_size_m,
    )
    head = box_mesh(
        "hammer",
        (head_size_m, head_length_m, head_size_m),
        center_m=(0, 0, head_size_m / 2),
        color=color,
    )
    b = handle_thickness_m / 2
    path = np.array(
        [
            [t * handle_length_m, 0.0, head_size_m / 2 + t * (b - head_size_m / 2)]
            for t in np.linspace(0, 1, 12)
        ]
    )
    handle = sweep(
        "hammer",
        path,
        (handle_width_m / 2, b),
        sides=segments_for(handle_width_m / 2, tol_m),
        color=handle_color,
        label=HANDLE,
        up_hint=(0, 0, 1),
    )
    params = {
        "handle_length_m": handle_length_m,
        "handle_width_m": handle_width_m,
        "handle_thickness_m": handle_thickness_m,
        "head_length_m": head_length_m,
        "head_size_m": head_size_m,
    }
    return ObjectModel(
        "hammer",
        "procedural",
        "handle",
        _centre_footprint(concat("hammer", [head, handle])),
        params,
    )


def _flat_handle(
    name: str,
    length_m: float,
    width_m: float,
    thickness_m: float,
    x0: float,
    z0: float,
    tol_m: float,
    color: Sequence[float],
) -> Mesh:
    """A flat handle from x0 along +x, lifted at its start to height z0 and
    resting on the table at its end (cutlery lying on a table)."""
    b = thickness_m / 2
    path = np.array(
        [
            [x0 + t * length_m, 0.0, b + (1 - t) ** 2 * max(z0 - b, 0.0)]
            for t in np.linspace(0, 1, 16)
        ]
    )
    # Cutlery handles widen towards the end.
    hw = np.stack([np.linspace(0.6, 1.0, 16) * width_m / 2, np.full(16, b)], axis=1)
    return sweep(
        name,
        path,
        hw,
        sides=segments_for(width_m / 2, tol_m),
        color=color,
        label=HANDLE,
        up_hint=(0, 0, 1),
    )


def spoon(
    *,
    bowl_length_m: float = 0.06,
    bowl_width_m: float = 0.04,
    handle_length_m: float = 0.13,
    handle_width_m: float = 0.014,
    color: Sequence[float] = (0.75, 0.75, 0.78),
    tol_m: float = DEFAULT_TOL_M,
) -> ObjectModel:
    """A spoon lying on its back: a shallow ellipsoidal bowl and a flat handle."""
    _positive(
        bowl_length_m=bowl_length_m,
        bowl_width_m=bowl_width_m,
        handle_length_m=handle_length_m,
        handle_width_m=handle_width_m,
    )
    bowl = ellipsoid((bowl_length_m / 2, bowl_width_m / 2, 0.007), color=color, tol_m=tol_m).mesh
    handle = _flat_handle(
        "spoon",
        handle_length_m,
        handle_width_m,
        0.003,
        bowl_length_m / 2 - 0.005,
        0.012,
        tol_m,
        color,
    )
    params = {
        "bowl_length_m": bowl_length_m,
        "bowl_width_m": bowl_width_m,
        "handle_length_m": handle_length_m,
        "handle_width_m": handle_width_m,
    }
    return ObjectModel(
        "spoon", "procedural", "handle", _centre_footprint(concat("spoon", [bowl, handle])), params
    )


def fork(
    *,
    head_length_m: float = 0.05,
    head_width_m: float = 0.025,
    handle_length_m: float = 0.13,
    handle_width_m: float = 0.013,
    color: Sequence[float] = (0.75, 0.75, 0.78),
    tol_m: float = DEFAULT_TOL_M,
) -> ObjectModel:
    """A fork lying flat: four tines on a thin neck, and a flat handle."""
    _positive(
        head_length_m=head_length_m,
        head_width_m=head_width_m,
        handle_length_m=handle_length_m,
        handle_width_m=handle_width_m,
    )
    t = 0.0025
    neck_len = 0.35 * head_length_m
    parts = [
        box_mesh(
            "fork", (neck_len, head_width_m, t), center_m=(-neck_len / 2, 0, t / 2), color=color
        )
    ]
    tine_w = head_width_m / 7.0
    for k in range(4):
        y = -head_width_m / 2 + tine_w / 2 + k * 2 * tine_w
        tine_len = head_length_m - neck_len
        parts.append(
            box_mesh(
                "fork",
                (tine_len, tine_w, t),
                center_m=(-neck_len - tine_len / 2, y, t / 2),
                color=color,
            )
        )
    parts.append(
        _flat_handle("fork", handle_length_m, handle_width_m, 0.003, -0.003, 0.008, tol_m, color)
    )
    params = {
        "head_length_m": head_length_m,
        "head_width_m": head_width_m,
        "handle_length_m": handle_length_m,
        "handle_width_m": handle_width_m,
    }
    return ObjectModel(
        "fork", "procedural", "handle", _centre_footprint(concat("fork", parts)), params
    )


def knife(
    *,
    blade_length_m: float = 0.11,
    blade_width_m: float = 0.02,
    handle_length_m: float = 0.1,
    handle_width_m: float = 0.018,
    handle_thickness_m: float = 0.012,
    color: Sequence[float] = (0.8, 0.8, 0.82),
    handle_color: Sequence[float] = (0.1, 0.1, 0.1),
    tol_m: float = DEFAULT_TOL_M,
) -> ObjectModel:
    """A table knife lying flat: a thin blade on the table and a thicker handle."""
    _positive(
        blade_length_m=blade_length_m,
        blade_width_m=blade_width_m,
        handle_length_m=handle_length_m,
        handle_width_m=handle_width_m,
    )
    blade = box_mesh(
        "knife",
        (blade_length_m, blade_width_m, 0.002),
        center_m=(-blade_length_m / 2, 0, 0.001),
        color=color,
    )
    b = handle_thickness_m / 2
    path = np.array([[-0.005 + s * handle_length_m, 0.0, b] for s in np.linspace(0, 1, 8)])
    handle = sweep(
        "knife",
        path,
        (handle_width_m / 2, b),
        sides=segments_for(handle_width_m / 2, tol_m),
        color=handle_color,
        label=HANDLE,
        up_hint=(0, 0, 1),
    )
    params = {
        "blade_length_m": blade_length_m,
        "blade_width_m": blade_width_m,
        "handle_length_m": handle_length_m,
        "handle_width_m": handle_width_m,
        "handle_thickness_m": handle_thickness_m,
    }
    return ObjectModel(
        "knife", "procedural", "handle", _centre_footprint(concat("knife", [blade, handle])), params
    )


def screwdriver(
    *,
    handle_length_m: float = 0.1,
    handle_radius_m: float = 0.015,
    shaft_length_m: float = 0.1,
    shaft_radius_m: float = 0.003,
    color: Sequence[float] = (0.8, 0.15, 0.1),
    shaft_color: Sequence[float] = (0.7, 0.7, 0.72),
    tol_m: float = DEFAULT_TOL_M,
) -> ObjectModel:
    """A screwdriver lying on the table: a round grip and a thin steel shaft."""
    _positive(
        handle_length_m=handle_length_m,
        handle_radius_m=handle_radius_m,
        shaft_length_m=shaft_length_m,
        shaft_radius_m=shaft_radius_m,
    )
    r = handle_radius_m
    grip_prof = [
        (0.0, 0.0),
        (0.7 * r, 0.0),
        (r, 0.15 * handle_length_m),
        (r, 0.85 * handle_length_m),
        (0.6 * r, handle_length_m),
        (0.0, handle_length_m),
    ]
    shaft_prof = [
        (0.0, -shaft_length_m),
        (shaft_radius_m, -shaft_length_m),
        (shaft_radius_m, 0.005),
        (0.0, 0.005),
    ]
    grip = revolve(
        "screwdriver", grip_prof, segments=segments_for(r, tol_m), color=color, label=HANDLE
    )
    shaft = revolve(
        "screwdriver",
        shaft_prof,
        segments=segments_for(shaft_radius_m, tol_m, 8),
        color=shaft_color,
    )
    # Revolve axis z -> model x, axis at the grip's radius above the table.
    rot = np.array(
        [[0.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, r], [0, 0, 0, 1.0]]
    )
    mesh = concat("screwdriver", [grip.transformed(rot), shaft.transformed(rot)])
    params = {
        "handle_length_m": handle_length_m,
        "handle_radius_m": handle_radius_m,
        "shaft_length_m": shaft_length_m,
        "shaft_radius_m": shaft_radius_m,
    }
    return ObjectModel("screwdriver", "procedural", "handle", _centre_footprint(mesh), params)


def drill(
    *,
    body_length_m: float = 0.17,
    body_radius_m: float = 0.03,
    grip_height_m: float = 0.11,
    grip_width_m: float = 0.045,
    grip_thickness_m: float = 0.032,
    color: Sequence[float] = (0.1, 0.35, 0.55),
    grip_color: Sequence[float] = (0.12, 0.12, 0.12),
    tol_m: float = DEFAULT_TOL_M,
) -> ObjectModel:
    """A pistol-grip drill standing on its battery: battery block, a grip
    tilted back by 15 degrees, the motor housing across the top and a chuck."""
    _positive(
        body_length_m=body_length_m,
        body_radius_m=body_radius_m,
        grip_height_m=grip_height_m,
        grip_width_m=grip_width_m,
        grip_thickness_m=grip_thickness_m,
    )
    battery_h = 0.035
    battery = box_mesh(
        "drill", (0.085, 0.065, battery_h), center_m=(0, 0, battery_h / 2), color=grip_color
    )
    tilt = math.radians(15.0)
    g0 = np.array([0.0, 0.0, battery_h - 0.005])
    g1 = g0 + (grip_height_m + 0.01) * np.array([-math.sin(tilt), 0.0, math.cos(tilt)])
    path = np.linspace(g0, g1, 10)
    grip = sweep(
        "drill",
        path,
        (grip_thickness_m / 2, grip_width_m / 2),
        sides=segments_for(grip_width_m / 2, tol_m),
        color=grip_color,
        label=HANDLE,
        up_hint=(0, 1, 0),
    )
    z_axis = battery_h + grip_height_m + body_radius_m * 0.6
    x_back = g1[0] - 0.03
    housing_prof = [
        (0.0, 0.0),
        (0.8 * body_radius_m, 0.0),
        (body_radius_m, 0.02),
        (body_radius_m, body_length_m * 0.8),
        (0.7 * body_radius_m, body_length_m * 0.85),
        (0.0, body_length_m * 0.85),
    ]
    chuck_prof = [
        (0.0, body_length_m * 0.84),
        (0.45 * body_radius_m, body_length_m * 0.84),
        (0.35 * body_radius_m, body_length_m),
        (0.0, body_length_m),
    ]
    rot = np.array(
        [[0.0, 0.0, 1.0, x_back], [0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, z_axis], [0, 0, 0, 1.0]]
    )
    housing = revolve(
        "drill", housing_prof, segments=segments_for(body_radius_m, tol_m), color=color
    ).transformed(rot)
    chuck = revolve(
        "drill",
        chuck_prof,
        segments=segments_for(0.45 * body_radius_m, tol_m),
        color=(0.15, 0.15, 0.15),
    ).transformed(rot)
    params = {
        "body_length_m": body_length_m,
        "body_radius_m": body_radius_m,
        "grip_height_m": grip_height_m,
        "grip_width_m": grip_width_m,
        "grip_thickness_m": grip_thickness_m,
    }
    return ObjectModel(
        "drill",
        "procedural",
        "handle",
        _centre_footprint(concat("drill", [battery, grip, housing, chuck])),
        params,
    )


def _centre_footprint(mesh: Mesh) -> Mesh:
    """Shift a mesh so it rests on z = 0 with the centre of its footprint's
    bounding rectangle on the z axis."""
    v = mesh.vertices_m.astype(np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    return mesh.translated([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])


#: Simple procedural shapes, by name.
PROCEDURAL_SIMPLE = ("sphere", "box", "cylinder", "lying_cylinder", "ellipsoid")
#: Procedural objects with a handle, by name.
PROCEDURAL_HANDLE = (
    "mug",
    "pan",
    "pitcher",
    "hammer",
    "spoon",
    "fork",
    "knife",
    "screwdriver",
    "drill",
)

_PALETTE = (
    (0.85, 0.2, 0.15),
    (0.15, 0.45, 0.85),
    (0.2, 0.7, 0.3),
    (0.95, 0.75, 0.1),
    (0.6, 0.3, 0.75),
    (0.95, 0.5, 0.1),
    (0.9, 0.9, 0.88),
    (0.1, 0.6, 0.65),
    (0.8, 0.35, 0.55),
)


def make_procedural(
    name: str, rng: np.random.Generator, *, tol_m: float = DEFAULT_TOL_M
) -> ObjectModel:
    """A procedural object of kind ``name`` with dimensions and colour drawn
    from plausible graspable ranges (widths 2-10 cm for simple shapes).

    Raises :class:`SynthError` for an unknown name."""
    color = _PALETTE[int(rng.integers(len(_PALETTE)))]

    def u(lo: float, hi: float) -> float:
        return float(rng.uniform(lo, hi))

    if name == "sphere":
        return sphere(u(0.02, 0.05), color=color, tol_m=tol_m)
    if name == "box":
        return box((u(0.03, 0.1), u(0.03, 0.1), u(0.03, 0.15)), color=color)
    if name == "cylinder":
        return cylinder(u(0.02, 0.045), u(0.05, 0.15), color=color, tol_m=tol_m)
    if name == "lying_cylinder":
        return lying_cylinder(u(0.015, 0.04), u(0.08, 0.2), color=color, tol_m=tol_m)
    if name == "ellipsoid":
        a, b, c = sorted((u(0.015, 0.05) for _ in range(3)), reverse=True)
        return ellipsoid((a, b, c), color=color, tol_m=tol_m)
    if name == "mug":
        return mug(u(0.035, 0.045), u(0.08, 0.11), color=color, tol_m=tol_m)
    if name == "pitcher":
        return pitcher(u(0.055, 0.075), u(0.17, 0.23), color=color, tol_m=tol_m)
    if name == "pan":
        return pan(u(0.09, 0.13), u(0.03, 0.05), handle_length_m=u(0.15, 0.2), tol_m=tol_m)
    if name == "hammer":
        return hammer(
            u(0.22, 0.3), handle_color=(u(0.5, 0.75), u(0.3, 0.5), u(0.1, 0.25)), tol_m=tol_m
        )
    if name == "spoon":
        return spoon(handle_length_m=u(0.1, 0.14), tol_m=tol_m)
    if name == "fork":
        return fork(handle_length_m=u(0.1, 0.14), tol_m=tol_m)
    if name == "knife":
        return knife(blade_length_m=u(0.09, 0.12), handle_color=color, tol_m=tol_m)
    if name == "screwdriver":
        return screwdriver(
            handle_length_m=u(0.08, 0.11), shaft_length_m=u(0.06, 0.12), color=color, tol_m=tol_m
        )
    if name == "drill":
        return drill(color=color, tol_m=tol_m)
    known = ", ".join(PROCEDURAL_SIMPLE + PROCEDURAL_HANDLE)
    raise SynthError(f"unknown procedural object {name!r}; known: {known}")
