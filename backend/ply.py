"""Binary PLY files read straight into compact numpy arrays, a chunk at a time.

Open3D reads a mesh into its own float64 vertex, float64 colour and int32 triangle vectors, and a
caller that wants numpy arrays of other types copies them again: for a long run's mesh that is
several hundred bytes per vertex at once. :func:`read_ply` reads the layout
:class:`backend.mapping.PlyWriter` and Open3D write (binary little-endian, fixed-size vertex
properties, triangles as ``list uchar int|uint vertex_indices``) into exactly the arrays asked for
(float64 positions, uint8 colours, uint32 triangles), with only a chunk of records more; it says
None for any other layout (ASCII, big-endian, polygons, float colours), for which the caller
falls back to Open3D. The values are those of the file, bit for bit.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.errors import BackendError

#: PLY scalar types -> little-endian numpy types.
_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "<i2", "int16": "<i2",
    "ushort": "<u2", "uint16": "<u2", "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4",
    "float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8",
}
#: Records per chunk read (a few MB of the file at a time).
CHUNK = 1 << 17


@dataclass
class _Element:
    name: str
    count: int
    dtype: np.dtype | None  # None: a property list other than a triangle list (not read here)
    triangles: bool = False


def _header(fh) -> list[_Element] | None:
    if fh.readline().strip() != b"ply":
        return None
    elements: list[_Element] = []
    props: list[tuple[str, str]] = []
    bad = False

    def close() -> None:
        nonlocal props, bad
        if elements:
            el = elements[-1]
            if bad:
                el.dtype = None
            elif len(props) == 1 and props[0][0] == "face-list":
                el.dtype, el.triangles = np.dtype([("n", "u1"), ("v", props[0][1], (3,))]), True
            elif any(name == "face-list" for name, _ in props):
                el.dtype = None
            else:
                el.dtype = np.dtype(props)
        props, bad = [], False

    binary_le = False
    while True:
        line = fh.readline()
        if not line:
            return None
        words = line.decode("ascii", "replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            binary_le = words[1:2] == ["binary_little_endian"]
        elif words[0] == "element":
            close()
            elements.append(_Element(words[1], int(words[2]), None))
        elif words[0] == "property" and elements:
            if words[1] == "list":
                item_type = _TYPES.get(words[3])
                if (words[2] in ("uchar", "uint8") and item_type in ("<i4", "<u4")
                        and words[4] in ("vertex_indices", "vertex_index")):
                    props.append(("face-list", item_type))
                else:
                    bad = True
            elif words[1] in _TYPES:
                props.append((words[2], _TYPES[words[1]]))
            else:
                bad = True
        elif words[0] == "end_header":
            close()
            return elements if binary_le else None


class PlyVertices:
    """The vertex positions of a binary PLY, read from the file a chunk at a time whenever they
    are iterated (nothing of them is held in between): :func:`ply_vertices`.

    Attributes:
        count: vertices in the file.
    """

    def __init__(self, path: Path, offset: int, element: _Element, chunk: int):
        self.path, self._offset, self._element, self._chunk = path, offset, element, int(chunk)
        self.count = element.count

    def __len__(self) -> int:
        return self.count

    def __iter__(self):
        """``(n, 3)`` float64 positions, in file order, at most ``chunk`` rows each."""
        with open(self.path, "rb") as fh:
            fh.seek(self._offset)
            for _, records in _chunks(fh, self._element, self.path, self._chunk):
                yield np.stack([records["x"], records["y"], records["z"]], axis=1).astype(np.float64, copy=False)


@contextmanager
def _opened(path: str | os.PathLike):
    """``(open binary file, its elements or None)``, the file positioned after the header.

    Raises:
        BackendError: the file is missing.
    """
    path = Path(path)
    if not path.is_file():
        raise BackendError(f"{path}: PLY file not found")
    with open(path, "rb") as fh:
        yield fh, _header(fh)


def ply_vertices(path: str | os.PathLike, chunk: int | None = None) -> PlyVertices | None:
    """The vertices of a binary little-endian PLY as a :class:`PlyVertices` (re-readable chunks
    of ``chunk`` rows, default :data:`CHUNK`), or None for a layout :func:`read_ply` does not read.

    Raises:
        BackendError: the file is missing.
    """
    path = Path(path)
    with _opened(path) as (fh, elements):
        if elements is None:
            return None
        offset = fh.tell()
    for el in elements:
        if el.dtype is None or el.triangles and el.name == "vertex":
            return None
        if el.name == "vertex":
            if not {"x", "y", "z"} <= set(el.dtype.names):
                return None
            return PlyVertices(path, offset, el, CHUNK if chunk is None else chunk)
        offset += el.count * el.dtype.itemsize
    return None


def read_ply(
    path: str | os.PathLike, *, colors: bool = True, faces: bool = True,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None] | None:
    """``(vertices (V, 3) float64, colors (V, 3) uint8 or None, faces (F, 3) uint32 or None)``
    of a binary little-endian PLY, read a chunk at a time; None when the file has another layout
    (the caller reads it some other way).

    ``colors``/``faces`` False leave them unread (None). Colours are None when the file has no
    ``uchar red, green, blue``; faces None when it has no face element (a point cloud).

    Raises:
        BackendError: the file is missing, truncated, or a triangle index lies outside the vertices.
    """
    path = Path(path)
    with _opened(path) as (fh, elements):
        if elements is None:
            return None
        out_v = out_c = out_f = None
        for el in elements:
            if el.name == "vertex":
                names = el.dtype.names if el.dtype is not None else ()
                if el.triangles or not {"x", "y", "z"} <= set(names):
                    return None
                channels = [c for c in ("red", "green", "blue") if c in names]
                if channels and (len(channels) < 3 or any(el.dtype[c] != np.uint8 for c in channels)):
                    return None  # colours of another type: the caller's reader converts them
                rgb = colors and len(channels) == 3
                out_v = np.empty((el.count, 3), np.float64)
                out_c = np.empty((el.count, 3), np.uint8) if rgb else None
                for start, chunk in _chunks(fh, el, path):
                    stop = start + len(chunk)
                    for k, axis in enumerate("xyz"):
                        out_v[start:stop, k] = chunk[axis]
                    if out_c is not None:
                        for k, channel in enumerate(("red", "green", "blue")):
                            out_c[start:stop, k] = chunk[channel]
            elif el.name == "face":
                if out_v is None or el.dtype is None or not el.triangles:
                    return None
                if not faces:
                    break
                out_f = np.empty((el.count, 3), np.uint32)
                for start, chunk in _chunks(fh, el, path):
                    if np.any(chunk["n"] != 3):
                        return None  # polygons: not a triangle list
                    if chunk["v"].dtype.kind == "i" and chunk.size and chunk["v"].min() < 0:
                        raise BackendError(f"{path}: negative vertex index")
                    out_f[start : start + len(chunk)] = chunk["v"]
                if out_f.size and int(out_f.max()) >= len(out_v):
                    raise BackendError(f"{path}: face indices outside its {len(out_v)} vertices")
            elif el.dtype is None:
                return None  # an element of unknown size before the ones wanted
            elif out_v is not None and (out_f is not None or not faces):
                break
            else:
                fh.seek(el.count * el.dtype.itemsize, os.SEEK_CUR)
        if out_v is None:
            return None
        return out_v, out_c, out_f


def _chunks(fh, el: _Element, path: Path, chunk: int | None = None):
    start, size = 0, CHUNK if chunk is None else max(1, int(chunk))
    while start < el.count:
        n = min(size, el.count - start)
        records = np.fromfile(fh, dtype=el.dtype, count=n)
        if len(records) != n:
            raise BackendError(f"{path}: truncated ({el.name} {start + len(records)} of {el.count})")
        yield start, records
        start += n
