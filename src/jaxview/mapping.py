"""From a point cloud to the planes the optimizer uses (open3d), as in the paper:
segment planes, find their boundaries, subdivide non-rectangular surfaces.

Pipeline (`extract_planes`): voxel down-sampling, statistical outlier removal,
iterative RANSAC (`segment_plane`) until too few points remain; each plane's
inliers are split into connected pieces (DBSCAN), projected into the plane,
and fitted with the minimum-area oriented rectangle; a rectangle whose
occupancy (cells of an occupancy image that hold points) is below
``fill_split`` is cut into quadrants recursively, pieces below ``fill_drop``
or with too few points are dropped (the reference's thresholds, as
parameters). Normals point towards the sensor (free space).
"""

from __future__ import annotations

import dataclasses
import itertools
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from jaxview.scene import Plane, Scene
from jaxview.validate import MAX_COORD, npz_member_size, number

MAX_CLOUD_POINTS = 20_000_000  # 480 MB as float64 (N, 3)
MAX_CLOUD_BYTES = 2 << 30
TRIM = 0.003  # quantile trimmed at each end of a rectangle's extent (stray points)
SUFFIXES = (".ply", ".pcd", ".xyz", ".xyzn", ".xyzrgb", ".pts", ".npz", ".npy")


class CloudError(ValueError):
    """The point cloud cannot be used; the message says why."""


NEIGHBOURHOOD_VOXELS = 2.0  # `MappingParams.for_voxel`: neighbourhoods of at least this many voxels


@dataclasses.dataclass(frozen=True)
class MappingParams:
    voxel: float = 0.01  # m, down-sampling
    outlier_neighbors: int = 20
    outlier_std: float = 2.5
    distance_threshold: float = 0.015  # m, RANSAC inlier band (3 sigma of 5 mm noise)
    ransac_iterations: int = 1000
    min_plane_points: int = 150  # stop RANSAC when a plane has fewer inliers
    cluster_eps: float = 0.05  # m, DBSCAN neighbourhood for connected pieces
    normal_radius: float = 0.05  # m, neighbourhood for per-point normals
    normal_agreement: float = 0.8  # |cos| between a point's normal and its plane's to count as an inlier
    cell: float = 0.02  # m, finest occupancy image resolution (coarsened to 2x the point spacing)
    fill_split: float = 0.6
    fill_drop: float = 0.1
    min_piece_points: int = 40
    max_depth: int = 4
    max_planes: int = 64
    thickness: float = 0.02

    def __post_init__(self) -> None:
        """Every parameter finite and in range (a zero voxel or threshold would hang or crash open3d)."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type in ("int", int):
                number(value, "mapping", f.name, CloudError, lo=1, hi=10**7, integer=True)
            elif f.name in ("normal_agreement", "fill_split", "fill_drop"):
                number(value, "mapping", f.name, CloudError, lo=0.0, hi=1.0)
            else:
                number(value, "mapping", f.name, CloudError, lo=0.0, lo_open=True, hi=100.0)

    @staticmethod
    def for_voxel(voxel: float, **overrides) -> MappingParams:
        """Parameters for down-sampling at ``voxel`` (m): the DBSCAN and normal neighbourhoods
        (``cluster_eps``, ``normal_radius``) at least `NEIGHBOURHOOD_VOXELS` voxels, the spacing of
        the down-sampled points (at the defaults' 0.05 m a 0.05 m voxel leaves each point without
        neighbours and finds no plane); ``overrides`` win."""
        reach = NEIGHBOURHOOD_VOXELS * voxel
        defaults = MappingParams()
        kw = {"cluster_eps": max(defaults.cluster_eps, reach), "normal_radius": max(defaults.normal_radius, reach)}
        return MappingParams(voxel=voxel, **{**kw, **overrides})


# --------------------------------------------------------------------------- input
def load_cloud(path: str | Path) -> np.ndarray:
    """Read a cloud as (N, 3) float64. ASCII files (.xyz, .xyzn, .xyzrgb, .pts, ASCII .ply and
    .pcd) are parsed here, strictly: every data row holds the columns of numbers its header (or
    first row) declares and there are as many rows as the header declares; binary .pcd and
    binary .ply (vertices before any list element) are read here at their exact offsets, after
    their headers are checked against the file size; compressed .pcd and list-first .ply by
    open3d, which must give the declared number of points; .npz/.npy by numpy. Anything else is
    a `CloudError` naming the file and the problem (open3d alone returns zeros, leftovers or a
    partial cloud, or aborts)."""
    path = Path(path)
    if not path.is_file():
        raise CloudError(f"{path}: file not found")
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise CloudError(f"{path}: unsupported format {suffix!r} (use one of {', '.join(SUFFIXES)})")
    size = path.stat().st_size
    if size == 0:
        raise CloudError(f"{path}: empty file")
    if size > MAX_CLOUD_BYTES:
        raise CloudError(f"{path}: {size} bytes is larger than the {MAX_CLOUD_BYTES} a cloud file may have")
    if suffix in (".npz", ".npy"):
        points = _load_numpy_cloud(path, suffix)
    elif suffix == ".ply":
        points = _load_ply(path, size)
    elif suffix == ".pcd":
        points = _load_pcd(path, size)
    elif suffix == ".pts":
        points = _load_pts(path)
    else:
        points = _load_xyz(path)
    return validate_points(points, str(path))


def _load_numpy_cloud(path: Path, suffix: str) -> np.ndarray:
    """(N, 3) points from .npy, or .npz (array ``points`` or the first one); no pickles."""
    try:
        data = np.load(path, allow_pickle=False)
        if suffix == ".npz":
            with data:
                key = "points" if "points" in data.files else (data.files[0] if data.files else None)
                if key is None:
                    raise CloudError(f"{path}: no arrays in the file")
                _check_npz_member_size(path, data.zip, key if key in data.zip.namelist() else f"{key}.npy")
                data = data[key]
        if data.size > 3 * MAX_CLOUD_POINTS:
            raise CloudError(f"{path}: {data.size // 3} points, more than the {MAX_CLOUD_POINTS} a cloud may have")
        if data.dtype.kind not in "iuf":  # complex (its imaginary part dropped), bool, datetime, strings
            raise CloudError(f"{path}: coordinates must be real numbers, not dtype {data.dtype}")
        return np.asarray(data, float)
    except CloudError:
        raise
    except Exception as exc:  # numpy and zipfile raise several types for a corrupt file
        raise CloudError(f"{path}: unreadable: {type(exc).__name__}: {exc}") from exc


def _check_npz_member_size(path: Path, archive, member: str) -> None:
    """Refuse an .npz array of more than `MAX_CLOUD_POINTS` points from its header, before
    it is decompressed (a file of a few MB can hold an array of GBs)."""
    n, _ = npz_member_size(archive, member)
    if n > 3 * MAX_CLOUD_POINTS:
        raise CloudError(f"{path}: {n // 3} points, more than the {MAX_CLOUD_POINTS} a cloud may have")


def _open3d_points(path: Path, expected: int) -> np.ndarray:
    """A binary PLY or PCD read by open3d, which must give the ``expected`` points (on data it
    cannot read it returns none, or keeps what it had read)."""
    import open3d as o3d

    points = np.asarray(o3d.io.read_point_cloud(str(path), print_progress=False).points, float)
    if len(points) != expected:
        raise CloudError(f"{path}: open3d read {len(points)} points where the header declares {expected}: corrupt data")
    return points


# ASCII data: rows of numbers -------------------------------------------------
ROWS_CHUNK = 1 << 16  # lines parsed by one np.loadtxt call


def _read_rows(
    path: Path, start: int, line_no: int, rows: int, width: int | None, cols: list[int], skip: int = 0
) -> np.ndarray:
    """Columns ``cols`` of ``rows`` rows of numbers from byte ``start`` (line ``line_no``) on,
    after ``skip`` non-blank lines; blank lines are skipped. Every row must hold ``width``
    numbers (None: as many as the first row, at least 3). The caller has counted the lines."""
    out, got = [], 0
    with open(path, "rb") as fh:
        fh.seek(start)
        while skip > 0 and (line := fh.readline()):
            line_no += 1
            skip -= bool(line.strip())
        while got < rows and (lines := list(itertools.islice(fh, min(ROWS_CHUNK, rows - got)))):
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", UserWarning)  # a chunk of blank lines "contained no data"
                    block = np.loadtxt(lines, comments=None, ndmin=2, encoding="latin-1")
            except ValueError as exc:
                raise CloudError(_bad_row(path, lines, line_no, width, exc)) from None
            if len(block):
                if width is None:
                    width = block.shape[1]
                    if width < 3:
                        raise CloudError(f"{path}: rows of {width} numbers; a point needs 3 (x y z)")
                if block.shape[1] != width:
                    raise CloudError(_bad_row(path, lines, line_no, width, None))
                out.append(block[:, cols])
                got += len(block)
            line_no += len(lines)
    if got != rows:
        raise CloudError(f"{path}: {got} rows of numbers where its {rows} lines were counted")
    return np.concatenate(out) if out else np.zeros((0, 3))


def _bad_row(path: Path, lines: list[bytes], line_no: int, width: int | None, exc: Exception | None) -> str:
    """What is wrong with the first row of ``lines`` (from line ``line_no``) that is not ``width`` numbers."""
    for i, line in enumerate(lines):
        words = line.split()
        if not words:
            continue
        width = width or len(words)
        if len(words) != width:
            return f"{path}: line {line_no + i}: {len(words)} values where the rows hold {width}"
        for word in words:
            if not _is_number(word):
                return f"{path}: line {line_no + i}: {word[:40].decode('latin-1')!r} is not a number"
    return f"{path}: unreadable numbers in lines {line_no}-{line_no + len(lines) - 1}: {exc}"


def _is_number(word: bytes) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def _words(path: Path, start: int, chunk: int = 1 << 22):
    """Lists of the runs of non-whitespace bytes from byte ``start`` on, read in chunks."""
    carry = b""
    with open(path, "rb") as fh:
        fh.seek(start)
        while block := fh.read(chunk):
            words = (carry + block).split()
            carry = b"" if block[-1:].isspace() or not words else words.pop()
            yield words
    if carry:
        yield [carry]


def _word_stats(path: Path, start: int) -> tuple[int, int]:
    """The number of runs of non-whitespace bytes from byte ``start`` on, and the longest's length."""
    count = longest = 0
    for words in _words(path, start):
        count += len(words)
        longest = max(longest, max(map(len, words), default=0))
    return count, longest


def _count_lines(path: Path, start: int, chunk: int = 1 << 24) -> int:
    """Lines (with anything but whitespace on them) from byte ``start`` on, read in chunks."""
    count, tail = 0, b""
    with open(path, "rb") as fh:
        fh.seek(start)
        while block := fh.read(chunk):
            *whole, tail = (tail + block).split(b"\n")
            count += sum(1 for line in whole if line.strip())
    return count + (1 if tail.strip() else 0)


def _check_row_count(path: Path, start: int, declared: int, what: str) -> None:
    """The data lines from byte ``start`` on must be the ``declared`` count (``what`` says whose)."""
    held = _count_lines(path, start)
    if held < declared:
        raise CloudError(f"{path}: truncated {what}: it declares {declared} points, the file holds {held} data lines")
    if held > declared:
        raise CloudError(f"{path}: {what} holds {held} data lines, more than the {declared} points it declares")


XYZ_COMMENTS = (b"#", b"//")  # header lines before the data (CloudCompare writes "//X Y Z")


def _load_xyz(path: Path) -> np.ndarray:
    """An .xyz (.xyzn, .xyzrgb) file: rows of numbers, x y z first (each row as many as the
    first), after any header lines that start with ``#`` or ``//``; numbers separated by commas
    are refused by name (open3d reads none of them)."""
    start, line_no = 0, 1
    with open(path, "rb") as fh:
        while (line := fh.readline(PLY_MAX_HEADER)).lstrip().startswith(XYZ_COMMENTS) or (line and not line.strip()):
            start, line_no = start + len(line), line_no + 1
    if b"," in line:
        raise CloudError(f"{path}: line {line_no}: comma-separated numbers; an .xyz holds numbers separated by spaces")
    rows = _count_lines(path, start)
    if rows > MAX_CLOUD_POINTS:
        raise CloudError(f"{path}: {rows} lines, more points than the {MAX_CLOUD_POINTS}-point cap")
    return _read_rows(path, start, line_no, rows, None, [0, 1, 2])


def _load_pts(path: Path) -> np.ndarray:
    """A .pts file: its point count on the first line, then that many rows of x y z [i [r g b]]."""
    with open(path, "rb") as fh:
        first = fh.readline(256)
    words = first.split()
    if len(words) != 1 or not words[0].isdigit() or not (first.endswith(b"\n") or len(first) < 256):
        raise CloudError(f"{path}: a .pts file starts with its point count on a line of its own, got {first[:40]!r}")
    count = int(words[0])
    if count > MAX_CLOUD_POINTS:
        raise CloudError(f"{path}: .pts header claims {count} points, more than the {MAX_CLOUD_POINTS}-point cap")
    _check_row_count(path, len(first), count, ".pts")
    return _read_rows(path, len(first), 2, count, None, [0, 1, 2])


# PLY ---------------------------------------------------------------------------
PLY_MAX_LINE = 1000  # bytes: open3d's PLY reader (RPly, LINESIZE 1024) aborts the process on a longer header line
PLY_MAX_WORD = 256  # bytes: RPly reads a longer ASCII number as 0 ("Word too long")
PLY_MAX_HEADER = 65536  # bytes
PLY_FORMATS = (b"ascii", b"binary_little_endian", b"binary_big_endian")


PLY_NUMPY_TYPES = {
    **dict.fromkeys((b"char", b"int8"), "i1"),
    **dict.fromkeys((b"uchar", b"uint8"), "u1"),
    **dict.fromkeys((b"short", b"int16"), "i2"),
    **dict.fromkeys((b"ushort", b"uint16"), "u2"),
    **dict.fromkeys((b"int", b"int32"), "i4"),
    **dict.fromkeys((b"uint", b"uint32"), "u4"),
    **dict.fromkeys((b"float", b"float32"), "f4"),
    **dict.fromkeys((b"double", b"float64"), "f8"),
}
PLY_TYPE_BYTES = {kind: np.dtype(code).itemsize for kind, code in PLY_NUMPY_TYPES.items()}
PLY_FLOAT_TYPES = (b"float", b"float32", b"double", b"float64")


@dataclasses.dataclass
class _PlyElement:
    name: bytes
    count: int
    properties: list[tuple[bytes, bytes, bool]]  # (name, type (a list: its length's), is a list)

    def least_bytes(self) -> int:
        """Bytes of binary data per item at least (a list counts its length field only)."""
        return sum(PLY_TYPE_BYTES[kind] for _, kind, _ in self.properties)


def _check_ply_header(path: Path, size: int) -> tuple[bytes, int, int, list[_PlyElement]]:
    """The header of a PLY: (format, the data's first byte, its line number, the elements).

    Read line by line up to the first line that is ``end_header`` (a comment saying
    ``end_header`` does not end it), it must be in the first 64 KiB, hold no line of
    `PLY_MAX_LINE` bytes or more (RPly aborts the whole process on one: no exception to
    catch), only known keywords and property types, and a vertex element with float or double
    ``x``, ``y`` and ``z`` and at most `MAX_CLOUD_POINTS` items. A binary file must hold the
    bytes its elements need and end its header where RPly starts reading the data."""
    with open(path, "rb") as fh:
        head = fh.read(PLY_MAX_HEADER)
    lines, pos = [], 0
    while True:
        nl = head.find(b"\n", pos)
        line = head[pos:] if nl < 0 else head[pos:nl]
        if len(line) >= PLY_MAX_LINE:
            raise CloudError(
                f"{path}: a PLY header line of {PLY_MAX_LINE} bytes or more (open3d's reader aborts on it)"
            )
        if nl < 0 and not (line.strip() == b"end_header" and pos + len(line) == size):
            raise CloudError(
                f"{path}: not a PLY file open3d can read: no end_header line in its first {PLY_MAX_HEADER} bytes"
            )
        pos = len(head) if nl < 0 else nl + 1
        if line.strip() == b"end_header":
            break
        lines.append(line)
    data_start, line_no, end_line = pos, len(lines) + 2, line
    if not lines or lines[0].rstrip() != b"ply":
        raise CloudError(f"{path}: not a PLY file: its first line is {lines[0][:40] if lines else b''!r}, not 'ply'")
    fmt = lines[1].split() if len(lines) > 1 else []
    if len(fmt) != 3 or fmt[0] != b"format" or fmt[1] not in PLY_FORMATS or fmt[2] != b"1.0":
        raise CloudError(
            f"{path}: PLY header's second line must be 'format ascii|binary_little_endian|binary_big_endian 1.0', "
            f"got {(lines[1] if len(lines) > 1 else b'')[:80]!r}"
        )
    elements = _ply_elements(path, lines[2:])
    vertices = [e for e in elements if e.name == b"vertex"]
    if len(vertices) != 1:
        raise CloudError(f"{path}: a PLY header needs one vertex element, this one has {len(vertices)}")
    vertex = vertices[0]
    if vertex.count > MAX_CLOUD_POINTS:
        raise CloudError(
            f"{path}: PLY header claims {vertex.count} vertices, more than the {MAX_CLOUD_POINTS}-point cap"
        )
    kinds = {name: (b"list" if is_list else kind) for name, kind, is_list in vertex.properties}
    for axis in (b"x", b"y", b"z"):
        if kinds.get(axis) not in PLY_FLOAT_TYPES:
            got = "none" if axis not in kinds else f"type {kinds[axis].decode(errors='replace')}"
            raise CloudError(f"{path}: PLY vertices need a float or double property {axis.decode()}, got {got}")
    if fmt[1] == b"ascii":
        return fmt[1], data_start, line_no, elements
    # RPly starts the binary data one byte after the word end_header (two if the 'ply' line ends in \r\n)
    if end_line != (b"end_header\r" if lines[0].endswith(b"\r") else b"end_header"):
        raise CloudError(
            f"{path}: binary PLY's end_header line {end_line[:40]!r} is not 'end_header' ended as the 'ply' line "
            "is (open3d's reader would read the data from the wrong byte)"
        )
    needed = sum(e.count * e.least_bytes() for e in elements)
    if needed > size - data_start:
        raise CloudError(
            f"{path}: truncated PLY: its header claims {vertex.count} vertices ({needed} bytes of data "
            f"at least), the file holds {size - data_start}"
        )
    return fmt[1], data_start, line_no, elements


def _ply_elements(path: Path, lines: list[bytes]) -> list[_PlyElement]:
    """The elements declared by a PLY header's lines after its format line."""
    elements: list[_PlyElement] = []
    for line in lines:
        parts = line.split()
        if not parts or parts[0] in (b"comment", b"obj_info"):
            continue
        if parts[0] == b"element":
            if len(parts) != 3:
                raise CloudError(f"{path}: PLY header has a bad element line {line[:80]!r}")
            try:
                count = int(parts[2])
            except ValueError:
                raise CloudError(
                    f"{path}: PLY header has a bad {parts[1].decode(errors='replace')} count {parts[2]!r}"
                ) from None
            if count < 0:
                raise CloudError(f"{path}: PLY header has a negative element count {count}")
            elements.append(_PlyElement(parts[1], count, []))
        elif parts[0] == b"property":
            is_list = parts[1:2] == [b"list"]
            if len(parts) != (5 if is_list else 3) or not elements:
                raise CloudError(f"{path}: PLY header has a bad property line {line[:80]!r}")
            kinds = parts[2:4] if is_list else parts[1:2]
            for kind in kinds:
                if kind not in PLY_TYPE_BYTES:
                    raise CloudError(f"{path}: PLY header has an unknown property type {kind!r}")
            elements[-1].properties.append((parts[-1], kinds[0], is_list))
        else:
            raise CloudError(f"{path}: PLY header has an unexpected line {line[:80]!r}")
    return elements


def _load_ply(path: Path, size: int) -> np.ndarray:
    """A PLY's vertices: binary by open3d, ASCII parsed here, no number of `PLY_MAX_WORD` bytes
    or more (as documented; RPly reads one as 0). RPly reads ASCII data as a stream of words,
    whatever the lines: with one item a line (the usual layout) every vertex line must hold
    its properties' numbers; otherwise the words must be exactly the header's numbers (a file
    with list properties must hold one item a line)."""
    fmt, start, line_no, elements = _check_ply_header(path, size)
    vertex = next(e for e in elements if e.name == b"vertex")
    if fmt != b"ascii":
        return _binary_ply_points(path, size, fmt, start, elements, vertex)
    words, longest = _word_stats(path, start)
    if longest >= PLY_MAX_WORD:
        raise CloudError(f"{path}: an ASCII PLY number of {PLY_MAX_WORD} bytes or more (open3d's reader reads it as 0)")
    names = [name for name, _, _ in vertex.properties]
    cols = [names.index(axis) for axis in (b"x", b"y", b"z")]
    width = len(names)
    before = elements[: elements.index(vertex)]
    items = sum(e.count for e in elements if e.properties)
    skip_items = sum(e.count for e in before if e.properties)
    if any(is_list for e in elements for _, _, is_list in e.properties):
        if any(is_list for _, _, is_list in vertex.properties):
            raise CloudError(f"{path}: an ASCII PLY vertex element with a list property is not supported")
        held = _count_lines(path, start)
        if held != items:
            raise CloudError(
                f"{path}: {'truncated PLY: ' if held < items else ''}its header declares {items} items "
                f"({vertex.count} vertices), one a line, the file holds {held} data lines"
            )
        return _read_rows(path, start, line_no, vertex.count, width, cols, skip=skip_items)
    needed = sum(e.count * len(e.properties) for e in elements)
    if words != needed:
        raise CloudError(
            f"{path}: {'truncated PLY: ' if words < needed else ''}its header declares {needed} numbers of data "
            f"({vertex.count} vertices), the file holds {words}"
        )
    if _count_lines(path, start) == items:
        return _read_rows(path, start, line_no, vertex.count, width, cols, skip=skip_items)
    return _read_ply_words(path, start, sum(e.count * len(e.properties) for e in before), vertex.count, width, cols)


def _ply_record(element: _PlyElement, order: str) -> np.dtype:
    """The numpy record of one item of an element without list properties."""
    return np.dtype([(f"p{i}", order + PLY_NUMPY_TYPES[kind]) for i, (_, kind, _) in enumerate(element.properties)])


def _binary_ply_points(path: Path, size: int, fmt: bytes, start: int, elements: list, vertex) -> np.ndarray:
    """The vertices of a binary PLY, read here by numpy at their exact offset when no element
    before them has a list property (the usual layout: vertices first). open3d returns the
    declared count however little of it it could read (uninitialised memory for the rest,
    on a truncated mesh or an incomplete normal or colour triple it stops on), so only the
    rare list-before-vertices layout is left to it. With no list anywhere the file must end
    with the data (less than one vertex record spare)."""
    if any(is_list for _, _, is_list in vertex.properties):  # `_ply_record` would read only its length field
        raise CloudError(f"{path}: a binary PLY vertex element with a list property is not supported")
    before = elements[: elements.index(vertex)]
    if any(is_list for e in before for _, _, is_list in e.properties):
        return _open3d_points(path, vertex.count)
    order = "<" if fmt == b"binary_little_endian" else ">"
    offset = start + sum(e.count * _ply_record(e, order).itemsize for e in before)
    record = _ply_record(vertex, order)
    end = offset + vertex.count * record.itemsize
    if end > size:
        raise CloudError(f"{path}: truncated PLY: its vertices need bytes {offset}..{end}, the file holds {size}")
    if not any(is_list for e in elements for _, _, is_list in e.properties):
        rest = sum(e.count * _ply_record(e, order).itemsize for e in elements[elements.index(vertex) + 1 :])
        if size - end - rest >= record.itemsize:
            raise CloudError(
                f"{path}: PLY holds {size - end - rest} bytes more than its header declares (ASCII data under a "
                "binary header, or a wrong count)"
            )
    names = [name for name, _, _ in vertex.properties]
    with open(path, "rb") as fh:
        fh.seek(offset)
        data = np.frombuffer(fh.read(end - offset), record, count=vertex.count)
    return np.stack([data[f"p{names.index(axis)}"].astype(float) for axis in (b"x", b"y", b"z")], axis=1)


def _read_ply_words(path: Path, start: int, skip: int, count: int, width: int, cols: list[int]) -> np.ndarray:
    """Columns ``cols`` of ``count`` vertices of ``width`` numbers, after ``skip`` numbers, from
    the stream of words from byte ``start`` on (the caller has counted the words)."""
    out, pending, pos, end = [], np.zeros(0), 0, skip + count * width
    for words in _words(path, start):
        lo, hi = max(skip - pos, 0), min(end - pos, len(words))
        pos += len(words)
        if lo >= hi:
            continue
        try:
            values = np.concatenate([pending, np.array(words[lo:hi]).astype(float)])
        except ValueError:
            bad = next((w for w in words[lo:hi] if not _is_number(w)), b"?")
            raise CloudError(f"{path}: PLY vertex value {bad[:40].decode('latin-1')!r} is not a number") from None
        whole = len(values) // width * width
        out.append(values[:whole].reshape(-1, width)[:, cols])
        pending = values[whole:]
    return np.concatenate(out) if out else np.zeros((0, 3))


# PCD ---------------------------------------------------------------------------
PCD_MAX_HEADER = 65536  # bytes (open3d takes any number of comment lines)
PCD_MAX_LINE = 1024  # bytes: open3d reads a header line with fgets(1024)


def _check_pcd_header(path: Path, size: int) -> tuple[int, bytes, int, int, int, list[int]]:
    """The header of a PCD: (points, DATA kind, the data's first byte, its line number, numbers
    a point, the columns of x y z). Refused: a header without ``DATA`` in its first 64 KiB,
    fields without float ``x``, ``y`` and ``z`` (binary: float32, all open3d reads), SIZE, TYPE
    or COUNT lines that do not match FIELDS, and more points than the cap or the file holds
    (open3d allocates the claimed count first, then fills what it reads and leaves the rest as
    zeros): binary data's bytes (``SIZE`` x ``COUNT`` per point), or a compressed block's sizes."""
    with open(path, "rb") as fh:
        head = fh.read(PCD_MAX_HEADER)
    fields: dict[bytes, list[bytes]] = {}
    offset = lines = 0
    for line in head.split(b"\n"):
        offset += len(line) + 1
        lines += 1
        if len(line) >= PCD_MAX_LINE:  # open3d reads a header line in 1024-byte pieces: the rest as another line
            raise CloudError(f"{path}: a PCD header line of {PCD_MAX_LINE} bytes or more (open3d would misread it)")
        parts = line.split()
        if not parts or parts[0].startswith(b"#"):
            continue
        key = parts[0].upper()
        fields[b"FIELDS" if key == b"COLUMNS" else key] = parts[1:]
        if key == b"DATA":
            break
    else:
        raise CloudError(f"{path}: not a PCD file open3d can read: no DATA line in its first {PCD_MAX_HEADER} bytes")

    names = fields.get(b"FIELDS", [])

    def per_field(key: bytes, default: list | None, integer: bool = True) -> list:
        if key not in fields and default is not None:
            return default
        values = fields.get(key, [])
        try:
            values = [int(v) for v in values] if integer else values
        except ValueError:
            raise CloudError(f"{path}: PCD header has a bad {key.decode()} line {fields[key]!r}") from None
        if not values or len(values) != len(names) or (integer and min(values) < 0):
            raise CloudError(f"{path}: PCD header has no valid {key.decode()} line (one entry for each of FIELDS)")
        return values

    def ints(key: bytes) -> int:
        try:
            value = int(fields.get(key, [b"-1"])[0])
        except ValueError:
            raise CloudError(f"{path}: PCD header has a bad {key.decode()} line {fields[key]!r}") from None
        if value < 0:
            raise CloudError(f"{path}: PCD header has no valid {key.decode()} line")
        return value

    points = ints(b"POINTS") if b"POINTS" in fields else ints(b"WIDTH") * ints(b"HEIGHT")
    if points > MAX_CLOUD_POINTS:
        raise CloudError(f"{path}: PCD header claims {points} points, more than the {MAX_CLOUD_POINTS}-point cap")
    data = (fields[b"DATA"] or [b""])[0]
    if data not in (b"ascii", b"binary", b"binary_compressed"):  # open3d matches the word exactly, lower case
        raise CloudError(f"{path}: PCD DATA must be ascii, binary or binary_compressed, got {data[:40]!r}")
    if not names:
        raise CloudError(f"{path}: PCD header has no FIELDS line")
    counts = per_field(b"COUNT", [1] * len(names))
    types = per_field(b"TYPE", [b"F"] * len(names), integer=False)
    sizes = per_field(b"SIZE", [4] * len(names) if data == b"ascii" else None)
    cols = []
    for axis in (b"x", b"y", b"z"):
        if axis not in names:
            raise CloudError(f"{path}: PCD header has no {axis.decode()} field (FIELDS {b' '.join(names)[:80]!r})")
        i = names.index(axis)
        if types[i].upper() != b"F" or counts[i] < 1 or (data != b"ascii" and sizes[i] != 4):
            raise CloudError(
                f"{path}: PCD field {axis.decode()} must be a float{'' if data == b'ascii' else ' of SIZE 4'}, "
                f"got TYPE {types[i].decode(errors='replace')} SIZE {sizes[i]} COUNT {counts[i]}"
            )
        cols.append(sum(counts[:i]))
    for group in ((b"normal_x", b"normal_y", b"normal_z"),):
        present = [f for f in group if f in names]
        if data == b"binary_compressed" and 0 < len(present) < len(group):
            # open3d sizes its normals only when all three are there, then writes any that are: a segfault
            raise CloudError(f"{path}: a compressed PCD with {b' '.join(present).decode()} but not all of {group}")
    held = size - offset
    if data == b"ascii":
        return points, data, offset, lines + 1, sum(counts), cols
    stride = sum(a * b for a, b in zip(sizes, counts, strict=True))
    if data == b"binary":
        if points * stride > held:
            raise CloudError(
                f"{path}: truncated PCD: its header claims {points} points ({points * stride} bytes), "
                f"the file holds {held}"
            )
        if held - points * stride >= max(stride, 1):
            raise CloudError(
                f"{path}: PCD holds {held - points * stride} bytes more than its {points} points need (ASCII data "
                "under a binary header, or a wrong count)"
            )
    else:
        with open(path, "rb") as fh:
            fh.seek(offset)
            block = fh.read(8)
        if len(block) < 8:
            raise CloudError(f"{path}: truncated PCD: no compressed block after its header")
        compressed, raw = np.frombuffer(block, "<u4").tolist()
        if raw != points * stride or compressed > held - 8:
            raise CloudError(
                f"{path}: truncated or inconsistent PCD: its header claims {points} points ({points * stride} "
                f"bytes), the compressed block {raw} bytes in {compressed}, the file holds {held - 8}"
            )
    if data == b"binary":  # read here: the byte offset of x, y, z in a point (all float32, checked above)
        cols = [sum(sizes[j] * counts[j] for j in range(names.index(axis))) for axis in (b"x", b"y", b"z")]
        return points, data, offset, lines + 1, stride, cols
    return points, data, offset, lines + 1, sum(counts), cols


def _load_pcd(path: Path, size: int) -> np.ndarray:
    """A PCD's points: ASCII parsed here (``POINTS`` rows of its fields' numbers), binary read here
    by numpy (``stride`` bytes a point, x y z float32 at their offsets), binary_compressed (LZF)
    by open3d, which must give the declared count."""
    points, data, offset, line_no, width, cols = _check_pcd_header(path, size)
    if data == b"binary":
        record = np.dtype({"names": ["x", "y", "z"], "formats": ["<f4"] * 3, "offsets": cols, "itemsize": width})
        with open(path, "rb") as fh:
            fh.seek(offset)
            raw = np.frombuffer(fh.read(points * width), record, count=points)
        return np.stack([raw[a].astype(float) for a in ("x", "y", "z")], axis=1)
    if data != b"ascii":
        return _open3d_points(path, points)
    _check_row_count(path, offset, points, "PCD")
    return _read_rows(path, offset, line_no, points, width, cols)


def validate_points(points: np.ndarray, where: str = "cloud") -> np.ndarray:
    points = np.asarray(points, float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise CloudError(f"{where}: points must be (N, 3), got {points.shape}")
    if len(points) == 0:
        raise CloudError(f"{where}: the cloud is empty")
    if len(points) > MAX_CLOUD_POINTS:
        raise CloudError(f"{where}: {len(points)} points, more than the {MAX_CLOUD_POINTS} a cloud may have")
    bad = ~np.all(np.isfinite(points), axis=1)
    if bad.any():
        raise CloudError(
            f"{where}: {int(bad.sum())} of {len(points)} points are NaN or infinite (a depth camera's invalid "
            "pixels?): drop those rows first, e.g. points[np.isfinite(points).all(axis=1)]"
        )
    far = np.any(np.abs(points) > MAX_COORD, axis=1)
    if far.any():  # a sensor's placeholder (3.4e38), a unit error, or a reader's garbage; not a room
        raise CloudError(
            f"{where}: {int(far.sum())} of {len(points)} points lie beyond {MAX_COORD:g} m "
            f"(e.g. {points[np.argmax(far)].tolist()}); crop the cloud or fix its units"
        )
    return points


# --------------------------------------------------------------------------- rectangle fitting
def min_area_rectangle(xy: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Minimum-area rectangle of 2-D points (rotating calipers over the hull edges):
    (centre (2,), angle of the first side (rad), full size (2,))."""
    try:
        hull = xy[ConvexHull(xy).vertices]
    except QhullError as exc:
        raise CloudError("points are collinear or coincident: no plane can be fitted") from exc
    best = (np.inf, 0.0, None, None)
    edges = np.diff(np.vstack([hull, hull[:1]]), axis=0)
    for e in edges:
        ang = np.arctan2(e[1], e[0])
        c, s = np.cos(ang), np.sin(ang)
        R = np.array([[c, s], [-s, c]])
        r = hull @ R.T
        lo, hi = r.min(0), r.max(0)
        area = np.prod(hi - lo)
        if area < best[0]:
            best = (area, ang, (lo + hi) / 2 @ R, hi - lo)
    return best[2], best[1], best[3]


def fill_ratio(uv: np.ndarray, size: np.ndarray, cell: float) -> float:
    """Fraction of occupancy-image cells over the rectangle [-size/2, size/2] that hold points."""
    n = np.maximum(1, np.ceil(size / cell).astype(int))
    idx = np.floor((uv + size / 2) / size * n).astype(int)
    idx = np.clip(idx, 0, n - 1)
    occupied = np.zeros(n, bool)
    occupied[idx[:, 0], idx[:, 1]] = True
    return float(occupied.mean())


@dataclasses.dataclass
class _Frame:
    origin: np.ndarray
    normal: np.ndarray
    e1: np.ndarray
    e2: np.ndarray


def _plane_frame(points: np.ndarray, normal: np.ndarray) -> _Frame:
    n = normal / np.linalg.norm(normal)
    ref = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(ref, n)
    e1 /= np.linalg.norm(e1)
    return _Frame(points.mean(0), n, e1, np.cross(n, e1))


def _floats(v) -> tuple[float, ...]:
    return tuple(float(x) for x in v)


def rectangles(points: np.ndarray, frame: _Frame, params: MappingParams, name: str, depth: int = 0) -> list[Plane]:
    """Fit, test the fill, subdivide recursively: the rectangles covering a planar piece."""
    if len(points) < params.min_piece_points:
        return []
    rel = points - frame.origin
    xy = np.stack([rel @ frame.e1, rel @ frame.e2], axis=1)
    center2, ang, size = min_area_rectangle(xy)
    c, s = np.cos(ang), np.sin(ang)
    a1, a2 = c * frame.e1 + s * frame.e2, -s * frame.e1 + c * frame.e2
    center = frame.origin + center2[0] * frame.e1 + center2[1] * frame.e2
    uv = np.stack([(points - center) @ a1, (points - center) @ a2], axis=1)
    # robust extents: trimmed quantiles, rescaled so a uniform fill keeps its full size
    lo, hi = np.quantile(uv, TRIM, axis=0), np.quantile(uv, 1 - TRIM, axis=0)
    size = (hi - lo) / (1 - 2 * TRIM)
    center = center + ((lo + hi) / 2) @ np.stack([a1, a2])
    uv = uv - (lo + hi) / 2
    # cells no finer than twice the mean point spacing, so sparse scans do not look holey
    cell = max(params.cell, 2.0 * float(np.sqrt(np.prod(size) / len(points))))
    fill = fill_ratio(uv, size, cell)
    if fill < params.fill_drop:
        return []
    if fill >= params.fill_split or depth >= params.max_depth:
        u, sz = (a1, size) if size[0] >= size[1] else (a2, size[::-1])
        return [
            Plane(
                name, _floats(center), _floats(frame.normal), _floats(u), (float(sz[0]), float(sz[1])), params.thickness
            )
        ]
    out = []
    for qi, (su, sv) in enumerate(((-1, -1), (1, -1), (1, 1), (-1, 1))):
        sel = (np.sign(uv[:, 0] + 1e-12) == su) & (np.sign(uv[:, 1] + 1e-12) == sv)
        out += rectangles(points[sel], frame, params, f"{name}.{qi}", depth + 1)
    return out


# --------------------------------------------------------------------------- the pipeline
def extract_planes(
    points: np.ndarray, params: MappingParams | None = None, sensor=(0.0, 0.0, 1.0), progress=None, seed: int = 0
) -> tuple[list[Plane], list[int]]:
    """Planes found in a cloud, and the number of inliers behind each.

    ``sensor`` (m) orients normals towards free space; ``progress`` is an
    optional callable(fraction_done); ``seed`` makes RANSAC reproducible."""
    import open3d as o3d

    o3d.utility.random.seed(seed)
    params = params or MappingParams()
    points = validate_points(points)
    sensor_arr = np.asarray(sensor, float)
    if sensor_arr.shape != (3,) or not np.isfinite(sensor_arr).all():
        # a NaN sensor orients no normal: every plane would face a random side
        raise CloudError(f"cloud: the sensor position must be 3 finite numbers (m), got {sensor!r}")
    if len(points) < max(3, params.min_plane_points):
        raise CloudError(f"cloud: {len(points)} points are fewer than the {params.min_plane_points} a plane needs")
    cells = float(np.max(np.ptp(points, axis=0))) / params.voxel
    if cells >= 2**31:  # open3d's voxel grid indexes cells with 32-bit integers
        raise CloudError(f"cloud: a {params.voxel:g} m voxel is too small for the cloud's extent ({cells:.3g} cells)")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    try:
        pcd = pcd.voxel_down_sample(params.voxel)
    except RuntimeError as exc:  # open3d's own errors, as this module's
        raise CloudError(f"cloud: open3d could not down-sample it: {exc}") from exc
    if len(pcd.points) > params.outlier_neighbors:
        pcd, _ = pcd.remove_statistical_outlier(params.outlier_neighbors, params.outlier_std)
    total = len(pcd.points)
    if total < params.min_plane_points:
        raise CloudError(f"cloud: {total} points left after filtering, fewer than {params.min_plane_points}")
    check_not_collinear(np.asarray(pcd.points))
    # per-point normals, so the edge strips of perpendicular faces are not taken as inliers
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=params.normal_radius, max_nn=30))
    sensor = np.asarray(sensor, float)
    planes, counts = [], []
    remaining = pcd
    while len(remaining.points) >= params.min_plane_points and len(planes) < params.max_planes:
        model, inliers = remaining.segment_plane(params.distance_threshold, 3, params.ransac_iterations)
        if len(inliers) < params.min_plane_points:
            break
        normal = np.asarray(model[:3], float) / np.linalg.norm(model[:3])
        agree = np.abs(np.asarray(remaining.normals)[inliers] @ normal) >= params.normal_agreement
        if agree.sum() >= params.min_plane_points:
            inliers = list(np.asarray(inliers)[agree])
        plane_pcd = remaining.select_by_index(inliers)
        remaining = remaining.select_by_index(inliers, invert=True)
        labels = np.asarray(plane_pcd.cluster_dbscan(params.cluster_eps, min_points=5))
        pts = np.asarray(plane_pcd.points)
        for lab in sorted(set(labels.tolist()) - {-1}):
            piece = pts[labels == lab]
            if len(piece) < params.min_piece_points:
                continue
            n = normal / np.linalg.norm(normal)
            if n @ (sensor - piece.mean(0)) < 0:
                n = -n
            # refine the normal on the piece (least squares), keep its orientation
            _, _, vt = np.linalg.svd(piece - piece.mean(0), full_matrices=False)
            n_fit = vt[2] * np.sign(vt[2] @ n)
            found = rectangles(piece, _plane_frame(piece, n_fit), params, f"plane-{len(planes)}")
            for p in found:
                planes.append(p)
                counts.append(
                    int(
                        np.sum(
                            np.abs((piece - np.asarray(p.center)) @ np.asarray(p.normal)) < params.distance_threshold
                        )
                    )
                )
        if progress:
            progress(1.0 - len(remaining.points) / total)
    if not planes:
        narrow = min(params.cluster_eps, params.normal_radius) < NEIGHBOURHOOD_VOXELS * params.voxel
        hint = (
            f"; cluster_eps {params.cluster_eps:g} m and normal_radius {params.normal_radius:g} m should be at least "
            f"{NEIGHBOURHOOD_VOXELS:g} voxels ({NEIGHBOURHOOD_VOXELS * params.voxel:g} m): MappingParams.for_voxel"
            if narrow
            else ""
        )
        raise CloudError(f"cloud: no plane found (the points do not lie on planar surfaces{hint})")
    planes = [dataclasses.replace(p, name=f"plane-{i}") for i, p in enumerate(planes)]
    return planes, counts


def check_not_collinear(points: np.ndarray, tol: float = 1e-3) -> None:
    centered = points - points.mean(0)
    s = np.linalg.svd(centered[:: max(1, len(points) // 5000)], compute_uv=False)
    if len(s) < 2 or s[1] < tol * max(s[0], 1e-12):
        raise CloudError("cloud: all points are collinear (or coincident): no plane can be fitted")


def scene_from_cloud(
    points: np.ndarray, name: str = "mapped", params: MappingParams | None = None, sensor=(0.0, 0.0, 1.0), progress=None
) -> tuple[Scene, list[int]]:
    planes, counts = extract_planes(points, params, sensor, progress)
    return Scene(name, tuple(planes)), counts
