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
import re
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from jaxview.scene import Plane, Scene
from jaxview.validate import MAX_COORD, number

MAX_CLOUD_POINTS = 20_000_000  # 480 MB as float64 (N, 3)
MAX_CLOUD_BYTES = 2 << 30
TRIM = 0.003  # quantile trimmed at each end of a rectangle's extent (stray points)
SUFFIXES = (".ply", ".pcd", ".xyz", ".pts", ".npz", ".npy")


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
    """Read a cloud (.ply .pcd .xyz .pts via open3d, .npz/.npy via numpy) as (N, 3) float64."""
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
    else:
        import open3d as o3d

        if suffix == ".ply":
            _check_ply_header(path, size)
        elif suffix == ".pcd":
            _check_pcd_header(path, size)
        pcd = o3d.io.read_point_cloud(str(path))
        points = np.asarray(pcd.points, float)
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
        return np.asarray(data, float)
    except CloudError:
        raise
    except Exception as exc:  # numpy and zipfile raise several types for a corrupt file
        raise CloudError(f"{path}: unreadable: {type(exc).__name__}: {exc}") from exc


def _check_npz_member_size(path: Path, archive, member: str) -> None:
    """Refuse an .npz array of more than `MAX_CLOUD_POINTS` points from its header, before
    it is decompressed (a file of a few MB can hold an array of GBs)."""
    with archive.open(member) as fh:
        version = np.lib.format.read_magic(fh)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, _ = read_header(fh)
    n = int(np.prod(shape, dtype=object)) if shape else 1
    if n > 3 * MAX_CLOUD_POINTS:
        raise CloudError(f"{path}: {n // 3} points, more than the {MAX_CLOUD_POINTS} a cloud may have")


PLY_MAX_LINE = 1000  # bytes: open3d's PLY reader (RPly) aborts the process on a header line of ~1 KiB
PLY_MAX_WORD = 256  # bytes: RPly reads a longer ASCII number as 0 ("Word too long")
PLY_MAX_HEADER = 65536  # bytes


def _has_long_word(path: Path, n: int, chunk: int = 1 << 24) -> bool:
    """Whether the file holds a run of ``n`` or more non-whitespace bytes (read in chunks)."""
    pattern = re.compile(rb"\S{%d,}" % n)
    tail = b""
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            if pattern.search(tail + block):
                return True
            tail = block[-n:]
    return False


def _check_ply_header(path: Path, size: int) -> None:
    """Refuse a PLY that open3d's reader would crash on or misread: a header without
    ``end_header`` in its first 64 KiB, a header line of `PLY_MAX_LINE` bytes or more (RPly
    aborts the whole process on one: no exception to catch), in an ASCII file a number of
    `PLY_MAX_WORD` bytes or more (read as 0), or a header that claims more vertices than the
    file (or the cap) can hold."""
    with open(path, "rb") as fh:
        head = fh.read(PLY_MAX_HEADER)
    end = head.find(b"end_header")
    if end < 0:
        raise CloudError(f"{path}: not a PLY file open3d can read: no end_header in its first {PLY_MAX_HEADER} bytes")
    lines = head[:end].split(b"\n")
    if max(len(line) for line in lines) >= PLY_MAX_LINE:
        raise CloudError(f"{path}: a PLY header line of {PLY_MAX_LINE} bytes or more (open3d's reader aborts on it)")
    text = any(line.split()[:2] == [b"format", b"ascii"] for line in lines)
    if text and _has_long_word(path, PLY_MAX_WORD):
        raise CloudError(f"{path}: an ASCII PLY number of {PLY_MAX_WORD} bytes or more (open3d's reader reads it as 0)")
    elements = _ply_elements(path, lines)
    claimed = next((count for name, count, *_ in elements if name == b"vertex"), 0)
    if claimed > MAX_CLOUD_POINTS:
        raise CloudError(f"{path}: PLY header claims {claimed} vertices, more than the {MAX_CLOUD_POINTS}-point cap")
    data_start = end + len(b"end_header")
    data_start += 2 if head[data_start : data_start + 2] == b"\r\n" else 1  # the line's end: \n or \r\n
    if text:  # RPly reads numbers, whatever the lines: at least one per property of every item
        numbers_held = _count_words(path, data_start)
        needed = sum(count * properties for _, count, _, properties in elements)
        if numbers_held < needed:
            raise CloudError(
                f"{path}: truncated PLY: its header claims {needed} numbers of data at least "
                f"({claimed} vertices), the file holds {numbers_held}"
            )
    else:
        needed = sum(count * least for _, count, least, _ in elements)
        if needed > size - data_start:
            raise CloudError(
                f"{path}: truncated PLY: its header claims {claimed} vertices ({needed} bytes of data "
                f"at least), the file holds {size - data_start}"
            )


PLY_TYPE_BYTES = {
    **dict.fromkeys((b"char", b"uchar", b"int8", b"uint8"), 1),
    **dict.fromkeys((b"short", b"ushort", b"int16", b"uint16"), 2),
    **dict.fromkeys((b"int", b"uint", b"int32", b"uint32", b"float", b"float32"), 4),
    **dict.fromkeys((b"double", b"float64"), 8),
}


def _ply_elements(path: Path, lines: list[bytes]) -> list[tuple[bytes, int, int, int]]:
    """The header's elements as (name, count, least binary bytes per item, properties per
    item): the bytes are the sum of its properties' sizes (a list counts its length field only)."""
    elements: list[list] = []
    for line in lines:
        parts = line.split()
        if parts[:1] == [b"element"]:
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
            elements.append([parts[1], count, 0, 0])
        elif parts[:1] == [b"property"] and elements:
            kind = (parts[2:3] if parts[1:2] == [b"list"] else parts[1:2]) or [b""]  # a list: its length's type
            if kind[0] not in PLY_TYPE_BYTES:
                raise CloudError(f"{path}: PLY header has an unknown property type {kind[0]!r}")
            elements[-1][2] += PLY_TYPE_BYTES[kind[0]]
            elements[-1][3] += 1
    return [tuple(e) for e in elements]


def _count_words(path: Path, start: int, chunk: int = 1 << 24) -> int:
    """Runs of non-whitespace bytes from byte ``start`` on, read in chunks."""
    count, carry = 0, b""
    with open(path, "rb") as fh:
        fh.seek(start)
        while block := fh.read(chunk):
            words = (carry + block).split()
            ends_in_space = block[-1:].isspace()
            count += len(words) if ends_in_space else max(len(words) - 1, 0)
            carry = b"" if ends_in_space or not words else words[-1]
    return count + (1 if carry else 0)


def _count_lines(path: Path, start: int, chunk: int = 1 << 24) -> int:
    """Lines (with anything but whitespace on them) from byte ``start`` on, read in chunks."""
    count, tail = 0, b""
    with open(path, "rb") as fh:
        fh.seek(start)
        while block := fh.read(chunk):
            *whole, tail = (tail + block).split(b"\n")
            count += sum(1 for line in whole if line.strip())
    return count + (1 if tail.strip() else 0)


PCD_MAX_HEADER = 65536  # bytes (open3d takes any number of comment lines)


def _check_pcd_header(path: Path, size: int) -> None:
    """Refuse a PCD whose header claims more points than the cap or the file holds (open3d
    allocates the claimed count first, then fills what it reads and leaves the rest as
    zeros): ``POINTS`` against the ASCII data lines, the binary data's bytes (``SIZE`` x
    ``COUNT`` per point), or a compressed block's sizes."""
    with open(path, "rb") as fh:
        head = fh.read(PCD_MAX_HEADER)
    fields: dict[bytes, list[bytes]] = {}
    offset = 0
    for line in head.split(b"\n"):
        offset += len(line) + 1
        parts = line.split()
        if not parts or parts[0].startswith(b"#"):
            continue
        fields[parts[0].upper()] = parts[1:]
        if parts[0].upper() == b"DATA":
            break
    else:
        raise CloudError(f"{path}: not a PCD file open3d can read: no DATA line in its first {PCD_MAX_HEADER} bytes")

    def ints(key: bytes) -> list[int]:
        try:
            values = [int(v) for v in fields.get(key, [])]
        except ValueError:
            raise CloudError(f"{path}: PCD header has a bad {key.decode()} line {fields[key]!r}") from None
        if not values or min(values) < 0:
            raise CloudError(f"{path}: PCD header has no valid {key.decode()} line")
        return values

    points = ints(b"POINTS")[0] if b"POINTS" in fields else ints(b"WIDTH")[0] * ints(b"HEIGHT")[0]
    if points > MAX_CLOUD_POINTS:
        raise CloudError(f"{path}: PCD header claims {points} points, more than the {MAX_CLOUD_POINTS}-point cap")
    data = (fields[b"DATA"] or [b""])[0].lower()
    held = size - offset
    if data == b"ascii":
        lines_held = _count_lines(path, offset)
        if lines_held < points:
            raise CloudError(
                f"{path}: truncated PCD: its header claims {points} points, the file holds {lines_held} lines"
            )
        return
    sizes = ints(b"SIZE")
    counts = ints(b"COUNT") if b"COUNT" in fields else [1] * len(sizes)
    stride = sum(a * b for a, b in zip(sizes, counts, strict=False))
    if data == b"binary":
        if points * stride > held:
            raise CloudError(
                f"{path}: truncated PCD: its header claims {points} points ({points * stride} bytes), "
                f"the file holds {held}"
            )
    elif data == b"binary_compressed":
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
    else:
        raise CloudError(f"{path}: PCD DATA must be ascii, binary or binary_compressed, got {data!r}")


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
        raise CloudError(f"{where}: {int(bad.sum())} of {len(points)} points are NaN or infinite")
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
