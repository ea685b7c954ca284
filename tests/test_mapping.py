"""Point cloud -> planes: recovery on synthetic scans, subdivision, bad input, CLI."""

import numpy as np
import pytest

import jaxview as jv
from jaxview.cli import main
from jaxview.mapping import CloudError, MappingParams, extract_planes, load_cloud, min_area_rectangle
from jaxview.scan import l_panel, synthetic_scan

ORIGINS = [[-0.3, 0, 1.2], [0.2, -0.3, 1.0], [0.2, 0.3, 1.0], [0.3, 0, 0.3], [0.0, -0.5, 1.0]]


def on_rectangle(p: jv.Plane, pts: np.ndarray, tol: float = 0.03) -> np.ndarray:
    rel = pts - np.asarray(p.center)
    return (
        (np.abs(rel @ np.asarray(p.normal)) < tol)
        & (np.abs(rel @ np.asarray(p.u)) <= p.size[0] / 2)
        & (np.abs(rel @ np.asarray(p.v)) <= p.size[1] / 2)
    )


@pytest.fixture(scope="module")
def mapped(panel_scene):
    lpan, larea = l_panel()
    truth = list(panel_scene.planes) + lpan
    pts, _ = synthetic_scan(truth, ORIGINS, density=3000, noise=0.005, seed=0)
    planes, counts = extract_planes(pts, sensor=(0.2, 0.0, 1.0))
    return truth, lpan, larea, planes, counts


def test_large_planes_recovered(mapped):
    truth, _, _, planes, _ = mapped
    for tp in truth:
        if tp.area <= 0.1 or tp.name.startswith("l-panel"):
            continue
        cands = [p for p in planes if np.degrees(np.arccos(np.clip(np.dot(p.normal, tp.normal), -1, 1))) < 2.0]
        assert cands, f"{tp.name}: no plane with its normal (within 2 deg, oriented to free space)"
        best = min(cands, key=lambda p: np.linalg.norm(np.subtract(p.center, tp.center)))
        assert np.linalg.norm(np.subtract(best.center, tp.center)) < 0.02, tp.name
        np.testing.assert_allclose(sorted(best.size), sorted(tp.size), atol=0.03, err_msg=tp.name)


def test_no_spurious_planes(mapped):
    truth, _, _, planes, _ = mapped
    rng = np.random.default_rng(0)
    for p in planes:
        if p.area <= 0.05:
            continue
        # most of a found rectangle must lie on some true rectangle
        samples = (
            np.asarray(p.center)
            + rng.uniform(-0.5, 0.5, (400, 1)) * p.size[0] * np.asarray(p.u)
            + rng.uniform(-0.5, 0.5, (400, 1)) * p.size[1] * np.asarray(p.v)
        )
        covered = np.zeros(len(samples), bool)
        for tp in truth:
            covered |= on_rectangle(tp, samples)
        assert covered.mean() > 0.9, (p.name, p.center, p.size, covered.mean())


def test_l_panel_is_subdivided_with_good_coverage(mapped):
    _, lpan, larea, planes, _ = mapped
    rng = np.random.default_rng(1)
    inside = np.concatenate(
        [
            np.asarray(t.center)
            + rng.uniform(-0.5, 0.5, (4000, 1)) * t.size[0] * np.asarray(t.u)
            + rng.uniform(-0.5, 0.5, (4000, 1)) * t.size[1] * np.asarray(t.v)
            for t in lpan
        ]
    )
    mine = [p for p in planes if abs(p.center[1] + 1.2) < 0.03 and abs(p.normal[1]) > 0.99]
    assert len(mine) >= 2  # an L is not one rectangle
    covered = np.zeros(len(inside), bool)
    for p in mine:
        covered |= on_rectangle(p, inside)
    assert covered.mean() >= 0.9
    # overfill: found area outside the L, by sampling the found rectangles
    outside_area = 0.0
    for p in mine:
        s = (
            np.asarray(p.center)
            + rng.uniform(-0.5, 0.5, (4000, 1)) * p.size[0] * np.asarray(p.u)
            + rng.uniform(-0.5, 0.5, (4000, 1)) * p.size[1] * np.asarray(p.v)
        )
        out = ~(on_rectangle(lpan[0], s) | on_rectangle(lpan[1], s))
        outside_area += out.mean() * p.area
    assert outside_area <= 0.1 * larea


def test_min_area_rectangle_of_a_rotated_rectangle():
    rng = np.random.default_rng(0)
    ang = 0.4
    R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    pts = (rng.uniform([-0.5, -0.2], [0.5, 0.2], (2000, 2)) @ R.T) + [1.0, 2.0]
    c, a, size = min_area_rectangle(pts)
    np.testing.assert_allclose(c, [1.0, 2.0], atol=0.01)
    np.testing.assert_allclose(sorted(size), [0.4, 1.0], atol=0.01)


@pytest.mark.parametrize("case", ["empty", "nan", "few", "collinear", "missing", "garbage"])
def test_bad_clouds_are_clear_errors(case, tmp_path):
    path = tmp_path / "cloud.npy"
    if case == "empty":
        np.save(path, np.zeros((0, 3)))
    elif case == "nan":
        pts = np.random.default_rng(0).uniform(size=(1000, 3))
        pts[5] = np.nan
        np.save(path, pts)
    elif case == "few":
        np.save(path, np.random.default_rng(0).uniform(size=(10, 3)))
    elif case == "collinear":
        t = np.linspace(0, 1, 5000)
        np.save(path, np.stack([t, 2 * t, 0.5 + 0 * t], axis=1))
    elif case == "garbage":
        path = tmp_path / "cloud.ply"
        path.write_text("this is not a ply file\n")
    else:
        path = tmp_path / "nope.ply"
    with pytest.raises(CloudError):
        extract_planes(load_cloud(path))
    assert main(["planes", str(path), "-o", str(tmp_path / "out.yaml")]) == 2
    assert not (tmp_path / "out.yaml").exists()


def test_planes_cli_writes_a_scene_and_recording(tmp_path, panel_scene, capsys):
    import open3d as o3d

    pts, _ = synthetic_scan(list(panel_scene.planes), ORIGINS, density=1500, noise=0.005, seed=2)
    cloud = tmp_path / "scan.ply"
    o3d.io.write_point_cloud(str(cloud), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)))
    out = tmp_path / "mapped.yaml"
    assert (
        main(["planes", str(cloud), "-o", str(out), "--rrd", str(tmp_path / "planes.rrd"), "--sensor", "0.2", "0", "1"])
        == 0
    )
    scene = jv.load_scene(out)  # the output is a valid scene file
    assert len(scene.planes) >= 6
    assert (tmp_path / "planes.rrd").stat().st_size > 10_000
    assert "inliers" in capsys.readouterr().out
    # and it can replace a running planner's planes without recompiling
    planner = jv.ViewpointPlanner(panel_scene)
    x = np.array([0.0, -1.0, 0.8, 1.2])
    planner.step(x, x, panel_scene.q0)
    before = planner._step._cache_size()
    planner.set_planes(scene)
    planner.step(x, x, panel_scene.q0)
    assert planner._step._cache_size() == before


def test_box_faces_point_outwards_and_are_seen_from_outside():
    from jaxview.scan import box_faces

    faces = box_faces("crate", (0.5, 0.0, 0.3), (0.2, 0.1, 0.3))
    assert len(faces) == 6
    for f in faces:
        out = np.asarray(f.center) - [0.5, 0.0, 0.3]
        assert np.dot(out, f.normal) > 0 and abs(np.dot(f.u, f.normal)) < 1e-12
    assert sorted(round(f.area, 6) for f in faces) == sorted([0.08, 0.08, 0.24, 0.24, 0.12, 0.12])
    pts, own = synthetic_scan(faces, [[2.0, 0.0, 0.3]], density=2000, noise=0.0, seed=0)
    seen = set(own.tolist())
    plus_x = next(k for k, f in enumerate(faces) if f.normal[0] > 0.5)
    minus_x = next(k for k, f in enumerate(faces) if f.normal[0] < -0.5)
    assert plus_x in seen and minus_x not in seen  # the near face is scanned, the far one hidden


def test_a_voxel_too_small_for_the_cloud_is_a_clear_error():
    """open3d's voxel grid indexes cells with 32-bit integers: a 1e-9 m voxel over a 3 m
    cloud is a CloudError naming the voxel, not open3d's RuntimeError."""
    pts = np.random.default_rng(0).uniform(0, 3, (2000, 3))
    with pytest.raises(CloudError, match="too small"):
        extract_planes(pts, MappingParams(voxel=1e-9))


def test_an_ascii_ply_with_long_lines_of_short_numbers_loads(tmp_path):
    """Reviewed: open3d reads ASCII lines of any length; only a header line of about 1 KiB
    (the process aborts) or a number of 256 bytes (read as 0) are refused."""
    extra = [f"property float p{i}" for i in range(300)]
    header = ["ply", "format ascii 1.0", "element vertex 3", "property float x", "property float y", "property float z"]
    rows = [" ".join([f"{v:.3f}" for v in xyz] + ["0.125"] * 300) for xyz in ((0, 0, 0), (1, 0, 0), (0, 1, 2))]
    path = tmp_path / "wide.ply"
    path.write_text("\n".join([*header, *extra, "end_header", *rows]) + "\n")
    assert min(len(r) for r in rows) > 1000
    np.testing.assert_allclose(load_cloud(path), [[0, 0, 0], [1, 0, 0], [0, 1, 2]])


CLOUD_FORMATS = [(".ply", True), (".ply", False), (".pcd", True), (".pcd", False), (".pcd", "compressed")]


@pytest.mark.parametrize(("suffix", "ascii"), CLOUD_FORMATS)
def test_clouds_open3d_writes_load_whole_and_truncated_copies_are_refused(tmp_path, suffix, ascii):
    """open3d's own files load point for point; the same file cut short is a CloudError, not
    the claimed count of points with the missing ones as zeros (what open3d returns)."""
    import open3d as o3d

    pts = np.random.default_rng(0).uniform(-1, 1, (500, 3))
    path = tmp_path / f"cloud{suffix}"
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    assert o3d.io.write_point_cloud(
        str(path), cloud, write_ascii=ascii is True, compressed=ascii == "compressed", print_progress=False
    )
    np.testing.assert_allclose(load_cloud(path), pts, atol=1e-4 if ascii is True else 1e-6)
    data = path.read_bytes()
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(data[: len(data) * 2 // 3])
    assert len(o3d.io.read_point_cloud(str(cut)).points) in (0, 500)  # what open3d alone makes of it
    with pytest.raises(CloudError, match="truncated"):
        load_cloud(cut)


@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        ("huge.pcd", b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 2000000000\nDATA ascii\n0 0 0\n", "cap"),
        ("neg.pcd", b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS -5\nDATA ascii\n0 0 0\n", "POINTS"),
        ("nodata.pcd", b"FIELDS x y z\nSIZE 4 4 4\nPOINTS 1\n0 0 0\n", "no DATA line"),
        ("neg.ply", b"ply\nformat ascii 1.0\nelement vertex -5\nproperty float x\nend_header\n", "negative"),
        ("type.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n0\n", "property type"),
    ],
)
def test_cloud_headers_that_claim_the_impossible_are_refused_before_reading(tmp_path, name, content, match):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(CloudError, match=match):
        load_cloud(path)


def test_an_npz_bomb_is_refused_from_its_header(tmp_path):
    """An .npz whose member claims 60 M points is refused from the member's header, before it
    is decompressed: here the archive holds only the first 2 % of that array (so reading it
    would fail as unreadable, not as too large), as a 1.4 MB file of zeros holds all of it."""
    import zipfile

    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf, zf.open("points.npy", "w", force_zip64=True) as fh:
        np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": (60_000_000, 3)})
        block = bytes(1 << 20)
        for _ in range(60_000_000 * 3 * 8 // len(block) // 50):
            fh.write(block)
    with pytest.raises(CloudError, match="60000000 points, more than"):
        load_cloud(path)


def test_a_coarse_voxel_widens_the_neighbourhoods(tmp_path, panel_scene):
    """At a 0.05 m voxel the default 0.05 m neighbourhoods leave each down-sampled point
    without neighbours: the error says so and names the fix; `MappingParams.for_voxel` (what
    `jaxview planes --voxel` uses) finds planes. (Fewer than at 0.01 m: the two largest here.)"""
    pts, _ = synthetic_scan(list(panel_scene.planes), ORIGINS, density=600, noise=0.005, seed=2)
    with pytest.raises(CloudError, match="for_voxel"):
        extract_planes(pts, MappingParams(voxel=0.05))
    params = MappingParams.for_voxel(0.05)
    assert params.cluster_eps == params.normal_radius == pytest.approx(0.1)
    assert MappingParams.for_voxel(0.01) == MappingParams()  # the default voxel keeps the defaults
    assert len(extract_planes(pts, params)) >= 2
    np.save(tmp_path / "scan.npy", pts)
    assert main(["planes", str(tmp_path / "scan.npy"), "-o", str(tmp_path / "s.yaml"), "--voxel", "0.05"]) == 0
    assert len(jv.load_scene(tmp_path / "s.yaml").planes) >= 2


def test_valid_cloud_layouts_the_header_checks_must_not_refuse(tmp_path):
    """Found by a review of the header checks: open3d reads each of these, so they load."""
    import io
    import zipfile

    xyz = np.arange(12.0).reshape(4, 3)
    ply = ["ply", "format ascii 1.0", "element vertex 4", *(f"property float {c}" for c in "xyz"), "end_header"]
    (tmp_path / "one_line.ply").write_text("\n".join([*ply, " ".join(map(str, xyz.ravel()))]) + "\n")  # numbers
    np.testing.assert_allclose(load_cloud(tmp_path / "one_line.ply"), xyz)
    props = [b"property float " + bytes([c]) for c in b"xyz"]
    binary = [b"ply", b"format binary_little_endian 1.0", b"element vertex 4", *props]
    body = b"\r\n".join([*binary, b"end_header"]) + b"\r\n" + xyz.astype("<f4").tobytes()
    (tmp_path / "crlf.ply").write_bytes(body)
    np.testing.assert_allclose(load_cloud(tmp_path / "crlf.ply"), xyz)
    (tmp_path / "crlf_cut.ply").write_bytes(body[:-1])  # one byte short: the \r\n is not data
    with pytest.raises(CloudError, match="truncated"):
        load_cloud(tmp_path / "crlf_cut.ply")
    comments = "".join(f"# comment line {i:03d} " + "x" * 80 + "\n" for i in range(60))  # a 6 KB header
    pcd = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 4\nHEIGHT 1\nPOINTS 4\nDATA ascii\n"
    (tmp_path / "comments.pcd").write_text(comments + pcd + "\n".join(" ".join(map(str, r)) for r in xyz) + "\n")
    np.testing.assert_allclose(load_cloud(tmp_path / "comments.pcd"), xyz)
    buf = io.BytesIO()
    np.save(buf, xyz)
    with zipfile.ZipFile(tmp_path / "bare.npz", "w") as zf:
        zf.writestr("points", buf.getvalue())  # a member without the .npy suffix
    np.testing.assert_allclose(load_cloud(tmp_path / "bare.npz"), xyz)


XYZ_PLY = b"element vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n"


@pytest.mark.parametrize(
    ("fmt", "after_header", "match"),
    [
        # RPly aborts the process ("Line too long", then a buffer overflow) on the long comment
        (b"ascii", b"comment " + b"ab " * 700 + b"\n", "header line"),
        (b"binary_little_endian", b"", "truncated"),  # 500 vertices claimed, 100 held: 400 zero rows loaded
    ],
    ids=["long-line-after-fake-end", "truncated-binary-behind-fake-end"],
)
def test_a_comment_saying_end_header_does_not_end_the_header(tmp_path, fmt, after_header, match):
    """The header ends at the first line that is ``end_header``: a ``comment end_header``
    line before it does not hide the real header from the checks."""
    head = b"ply\nformat " + fmt + b" 1.0\ncomment end_header\n" + after_header
    if fmt == b"ascii":
        body = XYZ_PLY + b"1 2 3\n4 5 6\n7 8 9\n"
    else:
        body = XYZ_PLY.replace(b"vertex 3", b"vertex 500") + np.ones((100, 3), "<f4").tobytes()
    path = tmp_path / "fake_end.ply"
    path.write_bytes(head + body)
    with pytest.raises(CloudError, match=match) as err:
        load_cloud(path)
    assert str(path) in str(err.value)
    ok = tmp_path / "ok.ply"  # the same comment in a sound file is just a comment
    ok.write_bytes(b"ply\nformat ascii 1.0\ncomment end_header\n" + XYZ_PLY + b"1 2 3\n4 5 6\n7 8 9\n")
    np.testing.assert_allclose(load_cloud(ok), [[1, 2, 3], [4, 5, 6], [7, 8, 9]])


PCD_HEAD = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 4\nHEIGHT 1\nPOINTS 4\nDATA ascii\n"


@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        # open3d: all 3 points, the rest of the row after 'abc' left as whatever memory held
        ("word.ply", b"ply\nformat ascii 1.0\n" + XYZ_PLY + b"1 2 3\n4 abc 6\n7 8 9\n", "line 9: 'abc' is not a"),
        # open3d: skips the short row, leaves the 4th point zero
        ("short.pcd", (PCD_HEAD + "1 1 1\n2 2 2\n3 3\n4 4 4\n").encode(), "line 11: 2 values where the rows hold 3"),
        ("short.xyz", b"1 1 1\n2 2\n3 3 3\n", "line 2: 2 values"),  # open3d: 2 points, the short row dropped
        ("trunc.pts", b"1000\n1 1 1\n2 2 2\n3 3 3\n", "truncated"),  # open3d: 1000 points, 997 zeros
        (
            "noz.ply",
            b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nend_header\n1 2\n4 5\n7 8\n",
            "property z, got none",
        ),  # open3d: scrambled values
        (  # open3d reads a binary float of SIZE 8 as 0: four zero points
            "double.pcd",
            PCD_HEAD.replace("SIZE 4 4 4", "SIZE 8 8 8").replace("ascii", "binary").encode()
            + np.ones((4, 3), "<f8").tobytes(),
            "SIZE 4",
        ),
    ],
    ids=["ply-word", "pcd-short-row", "xyz-short-row", "pts-truncated", "ply-no-z", "pcd-binary-float64"],
)
def test_ascii_data_is_parsed_strictly_and_xyz_must_be_floats(tmp_path, name, content, match):
    """A data row short of numbers, a word that is not one, fewer rows than declared, or no
    float x/y/z is a CloudError naming the file and the line; open3d returned wrong points."""
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(CloudError, match=match) as err:
        load_cloud(path)
    assert str(path) in str(err.value)


def _binary_ply(points, extra=(), order="<", header_extra=b"", tail=b""):
    """A binary PLY of ``points`` (N, 3) float32 with float properties ``extra`` (names) of zeros."""
    fmt = b"binary_little_endian" if order == "<" else b"binary_big_endian"
    names = ["x", "y", "z", *extra]
    head = b"ply\nformat " + fmt + b" 1.0\n" + header_extra + b"element vertex %d\n" % len(points)
    head += b"".join(b"property float " + n.encode() + b"\n" for n in names) + b"end_header\n"
    data = np.zeros((len(points), len(names)), order + "f4")
    data[:, :3] = points
    return head + data.tobytes() + tail


def test_binary_clouds_are_read_here_exactly(tmp_path):
    """Found by a review of this release's loader: open3d returned the declared count of points
    whatever it could read, uninitialised memory for the rest (an incomplete normal triple stops
    its PLY reader; ASCII rows under a binary header), and a binary PCD with an incomplete normal
    triple crashed the process. Binary PLY (vertices first) and PCD are now read by numpy."""
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (50, 3)).astype(np.float32)
    for name, data in (
        ("partial-normal.ply", _binary_ply(pts, extra=("ny", "nz"))),
        ("big-endian.ply", _binary_ply(pts, order=">")),
        ("ply-space.ply", _binary_ply(pts).replace(b"ply\n", b"ply \n", 1)),
        (
            "with-faces.ply",
            _binary_ply(pts).replace(b"end_header", b"element face 0\nproperty list uchar int vi\nend_header"),
        ),
    ):
        (tmp_path / name).write_bytes(data)
        np.testing.assert_array_equal(load_cloud(tmp_path / name), pts.astype(float), err_msg=name)
    pcd_head = (
        b"VERSION .7\nFIELDS x y z normal_x\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 50\nHEIGHT 1\nPOINTS 50\n"
    )
    rows = np.zeros((50, 4), "<f4")
    rows[:, :3] = pts
    (tmp_path / "partial-normal.pcd").write_bytes(pcd_head + b"DATA binary\n" + rows.tobytes())
    np.testing.assert_array_equal(load_cloud(tmp_path / "partial-normal.pcd"), pts.astype(float))
    ascii_rows = b"".join(b"%f %f %f\n" % tuple(p) for p in pts.tolist())
    bad = {
        "upper-case-data.pcd": (pcd_head + b"DATA BINARY\n" + rows.tobytes(), "DATA must be"),
        "ascii-under-binary.pcd": (pcd_head.replace(b"50", b"5") + b"DATA binary\n" + rows.tobytes(), "more than"),
        "long-line.pcd": (b"# " + b"a" * 1100 + b"\n" + pcd_head + b"DATA binary\n" + rows.tobytes(), "1024 bytes"),
        "compressed-partial-normal.pcd": (pcd_head + b"DATA binary_compressed\n" + bytes(16), "not all of"),
        "ascii-under-binary.ply": (_binary_ply(pts[:0]).replace(b"vertex 0", b"vertex 3") + ascii_rows, "more than"),
        "truncated.ply": (_binary_ply(pts)[:-7], "truncated"),
    }
    for name, (data, fragment) in bad.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(CloudError, match=fragment):
            load_cloud(tmp_path / name)


def test_xyz_header_lines_and_the_formats_open3d_writes(tmp_path):
    """CloudCompare's '//X Y Z' header was refused as not a number, and .xyzn / .xyzrgb (which
    open3d writes) as unsupported formats (a review of this release's loader)."""
    pts = np.random.default_rng(1).uniform(-1, 1, (20, 3))
    rows = "".join(f"{x:.6f} {y:.6f} {z:.6f} 0.5 0.5 0.5\n" for x, y, z in pts)
    for name, text in (
        ("cc.xyz", "//X Y Z R G B\n" + rows),
        ("hash.xyz", "# x y z r g b\n\n" + rows),
        ("c.xyzrgb", rows),
    ):
        (tmp_path / name).write_text(text)
        np.testing.assert_allclose(load_cloud(tmp_path / name), pts, atol=1e-6, err_msg=name)
    (tmp_path / "commas.xyz").write_text("//X,Y,Z\n" + rows.replace(" ", ","))
    with pytest.raises(CloudError, match="comma-separated"):
        load_cloud(tmp_path / "commas.xyz")
