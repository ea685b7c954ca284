"""Malformed input, table-driven: every case asserts the exact outcome (the
exception type, or exit code 2) and a message naming the field at fault.

Run `python3 -m pytest -q tests/test_bad_input.py --durations=5` to see the
slowest case (none may take more than a second: a hang is a failure too)."""

import dataclasses

import jax
import numpy as np
import pytest
import yaml

import jaxview as jv
from helpers import PANEL_SCENE
from jaxview.cli import main
from jaxview.mapping import CloudError, MappingParams, load_cloud
from jaxview.sim.tasks import TaskError, load_task

BASE_SCENE = yaml.safe_load(PANEL_SCENE.read_text())
BILLION_LAUGHS = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n' + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [" + ",".join([f"*{chr(97 + i)}"] * 9) + "]\n" for i in range(8)
)
DEEP = "[" * 20000
HUGE_INT = "x: " + "9" * 400 + "\n"


def scene_with(**changes):
    """The bundled scene's YAML with top-level or dotted (``planes.0.size``) changes."""
    data = yaml.safe_load(PANEL_SCENE.read_text())
    for key, value in changes.items():
        parts = key.split(".")
        node = data
        for p in parts[:-1]:
            node = node[int(p)] if isinstance(node, list) else node[p]
        last = parts[-1]
        if value is DELETE:
            del node[int(last) if isinstance(node, list) else last]
        elif isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
    return yaml.safe_dump(data)


DELETE = object()

# (case id, YAML text, message fragment)
SCENES = [
    ("billion-laughs", BILLION_LAUGHS, "aliases"),
    ("deep-nesting", DEEP, "nesting deeper"),
    ("400-digit-int", HUGE_INT, "digits"),
    ("oversized", "name: x\n" + "# pad\n" * 200_000, "larger than"),
    ("not-a-mapping", "[1, 2]\n", "must be a mapping"),
    ("empty-file", "", "must be a mapping"),
    ("bad-yaml", "a: [1, 2\n", "not valid YAML"),
    ("unknown-top-key", scene_with(colour="red"), "unknown field"),
    ("workspace-min-above-max", scene_with(**{"workspace.min": [0, 0, 3.0]}), "workspace"),
    ("workspace-absurd", scene_with(**{"workspace.max": [1e9, 2, 2]}), "'max'"),
    ("workspace-two-numbers", scene_with(**{"workspace.min": [0, 0]}), "'min'"),
    ("arm-not-mapping", scene_with(arm=3), "arm"),
    ("q0-not-a-list", scene_with(**{"arm.q0": 0.5}), "'q0'"),
    ("q0-string", scene_with(**{"arm.q0": [0, "a", 0, 0, 0, 0, 0]}), "'q0'"),
    ("q0-empty", scene_with(**{"arm.q0": []}), "'q0'"),
    ("q0-100-joints", scene_with(**{"arm.q0": [0.0] * 100}), "'q0'"),
    ("q0-nan", scene_with(**{"arm.q0": [0, float("nan"), 0, 0, 0, 0, 0]}), "'q0'"),
    ("q0-huge", scene_with(**{"arm.q0": [1e308, 0, 0, 0, 0, 0, 0]}), "'q0'"),
    ("start-three-numbers", scene_with(**{"drone.start": [0, 0, 1]}), "'start'"),
    ("start-outside-workspace", scene_with(**{"drone.start": [5.0, 0, 1, 0]}), "'start'"),
    ("start-yaw-inf", scene_with(**{"drone.start": [0, 0, 1, float("inf")]}), "'start'"),
    ("planes-not-a-list", scene_with(planes={"a": 1}), "planes must be a list"),
    ("plane-not-a-mapping", scene_with(**{"planes.0": 7}), "must be a mapping"),
    ("plane-missing-center", scene_with(**{"planes.0.center": DELETE}), "'center'"),
    ("plane-center-inf", scene_with(**{"planes.0.center": [float("inf"), 0, 0]}), "'center'"),
    ("plane-center-1e308", scene_with(**{"planes.0.center": [1e308, 0, 0]}), "'center'"),
    ("plane-center-bool", scene_with(**{"planes.0.center": [True, 0, 0]}), "'center'"),
    ("plane-normal-not-unit", scene_with(**{"planes.0.normal": [0, 0, 1.5]}), "'normal'"),
    ("plane-normal-string", scene_with(**{"planes.0.normal": ["x", 0, 1]}), "'normal'"),
    ("plane-u-not-orthogonal", scene_with(**{"planes.0.u": [0, 0, 1]}), "'u'"),
    ("plane-size-negative", scene_with(**{"planes.0.size": [-1, 1]}), "'size'"),
    ("plane-size-zero", scene_with(**{"planes.0.size": [0, 1]}), "'size'"),
    ("plane-size-huge", scene_with(**{"planes.0.size": [1e6, 1]}), "'size'"),
    ("plane-thickness-zero", scene_with(**{"planes.0.thickness": 0}), "'thickness'"),
    ("plane-thickness-huge", scene_with(**{"planes.0.thickness": 1e6}), "'thickness'"),
    ("plane-unknown-field", scene_with(**{"planes.0.colour": 1}), "unknown field"),
    ("duplicate-plane", scene_with(**{"planes.1.name": BASE_SCENE["planes"][0]["name"]}), "duplicate"),
    ("target-missing-position", scene_with(**{"targets.0.position": DELETE}), "'position'"),
    ("target-position-nan", scene_with(**{"targets.0.position": [0, float("nan"), 0]}), "'position'"),
    ("duplicate-target", scene_with(**{"targets.1.name": BASE_SCENE["targets"][0]["name"]}), "duplicate"),
    ("binary-garbage", "\x00\x01\x02\xff", "not valid YAML"),
    ("integer-and-null-keys", PANEL_SCENE.read_text() + "1: a\nnull: b\n", "unknown field"),
    ("set-as-key", PANEL_SCENE.read_text() + "? !!set {a: null}\n: 1\n", "unhashable key"),
    # found by a fault hunt: an empty numeric tag crashed PyYAML's constructor (IndexError); falsy
    # sections of the wrong type meant "none" or "the defaults"; names went through str()
    ("empty-float-tag", "name: !!float ''\n", "tagged value"),
    ("planes-zero", scene_with(planes=0), "planes must be a list"),
    ("planes-empty-mapping", scene_with(planes={}), "planes must be a list"),
    ("arm-false", scene_with(arm=False), "arm must be a mapping"),
    ("workspace-empty-list", scene_with(workspace=[]), "workspace must be a mapping"),
    ("name-null", scene_with(name=None), "'name'"),
    ("arm-model-null", scene_with(**{"arm.model": None}), "'model'"),
    ("plane-name-list", scene_with(**{"planes.0.name": [1, 2]}), "'name'"),
    ("target-name-null", scene_with(**{"targets.0.name": None}), "'name'"),
]


@pytest.mark.parametrize("text,fragment", [c[1:] for c in SCENES], ids=[c[0] for c in SCENES])
def test_bad_scene_files(tmp_path, text, fragment):
    path = tmp_path / "scene.yaml"
    path.write_text(text, errors="surrogateescape")
    with pytest.raises(jv.SceneError) as err:
        jv.load_scene(path)
    assert fragment in str(err.value) and str(path) in str(err.value)


ARM_CASES = [
    ("q0-three-joints", (0.0, 0.0, 0.0), "must have 7 joint angles"),
    ("q0-beyond-limits", (0, -0.34, 0, -1.66, 0, 1.32, 5.0), "joint 7 at 5 rad is outside its limits"),
    ("q0-eight-joints", (0.0,) * 8, "must have 7 joint angles"),
]


@pytest.mark.parametrize("q0,fragment", [c[1:] for c in ARM_CASES], ids=[c[0] for c in ARM_CASES])
def test_scene_arm_state_is_checked_against_the_arm(panel_scene, q0, fragment):
    with pytest.raises(jv.SceneError, match="q0") as err:
        jv.ViewpointPlanner(dataclasses.replace(panel_scene, q0=q0))
    assert fragment in str(err.value)


def test_missing_scene_file_and_arm_model(tmp_path):
    with pytest.raises(jv.SceneError, match="not found"):
        jv.load_scene(tmp_path / "none.yaml")
    path = tmp_path / "scene.yaml"
    path.write_text(scene_with(**{"arm.model": "missing_arm.xml"}))
    with pytest.raises(FileNotFoundError, match="arm model not found"):
        jv.ViewpointPlanner(jv.load_scene(path))


def task_text(steps, scene=str(PANEL_SCENE), **top):
    return yaml.safe_dump({"scene": scene, "steps": steps, **top})


TASKS = [
    ("duration-1e300", task_text([{"target": "e-stop", "duration": 1e300}]), "'duration'"),
    ("duration-zero", task_text([{"target": "e-stop", "duration": 0}]), "'duration'"),
    ("duration-negative", task_text([{"target": "e-stop", "duration": -1}]), "'duration'"),
    ("duration-bool", task_text([{"target": "e-stop", "duration": True}]), "'duration'"),
    ("duration-string", task_text([{"target": "e-stop", "duration": "5"}]), "'duration'"),
    ("dwell-negative", task_text([{"target": "e-stop", "dwell": -1}]), "'dwell'"),
    ("dwell-nan", task_text([{"target": "e-stop", "dwell": float("nan")}]), "'dwell'"),
    ("rpy-1e308", task_text([{"target": "e-stop", "rpy": [1e308, 0, 0]}]), "'rpy'"),
    ("rpy-two-numbers", task_text([{"target": "e-stop", "rpy": [0, 0]}]), "'rpy'"),
    ("position-string", task_text([{"position": "here"}]), "'position'"),
    ("position-1e9", task_text([{"position": [1e9, 0, 0]}]), "'position'"),
    ("target-and-position", task_text([{"target": "e-stop", "position": [0, 0, 0]}]), "exactly one"),
    ("neither", task_text([{"duration": 3}]), "exactly one"),
    ("unknown-target", task_text([{"target": "nope"}]), "no target named 'nope'"),
    ("no-steps", task_text([]), "non-empty"),
    ("steps-not-list", task_text({"a": 1}), "non-empty"),
    ("step-not-mapping", task_text([3]), "must be a mapping"),
    ("unknown-step-key", task_text([{"target": "e-stop", "speed": 3}]), "unknown field"),
    ("unknown-top-key", task_text([{"target": "e-stop"}], colour=1), "unknown field"),
    ("missing-scene", yaml.safe_dump({"steps": [{"target": "e-stop"}]}), "missing field 'scene'"),
    ("scene-not-found", task_text([{"target": "e-stop"}], scene="nowhere.yaml"), "scene file not found"),
    ("2000-steps", task_text([{"target": "e-stop"} for _ in range(2000)]), "more than the 1000"),
    ("billion-laughs", BILLION_LAUGHS, "aliases"),
    ("deep-nesting", DEEP, "nesting deeper"),
    ("4-hours-of-steps", task_text([{"target": "e-stop", "duration": 3600, "dwell": 3600} for _ in "ab"]), "7200 s"),
    ("integer-step-key", f"scene: {PANEL_SCENE}\nsteps:\n- {{target: e-stop, 1: 2}}\n", "unknown field"),
    ("integer-top-key", f"scene: {PANEL_SCENE}\n7: x\nsteps:\n- {{target: e-stop}}\n", "unknown field"),
]


@pytest.mark.parametrize("text,fragment", [c[1:] for c in TASKS], ids=[c[0] for c in TASKS])
def test_bad_task_files(tmp_path, text, fragment):
    path = tmp_path / "task.yaml"
    path.write_text(text)
    with pytest.raises(TaskError) as err:
        load_task(path)
    assert fragment in str(err.value)


CONFIGS = [
    ("w1-nan", "cost: {w1: .nan}\n", "cost.w1"),
    ("max-v-h-zero", "pd: {max_v_h: 0}\n", "pd.max_v_h"),
    ("control-rate-zero-flat", "control_rate_hz: 0\n", "rates.control_hz"),
    ("global-screen-zero", "search: {global_screen: 0}\n", "search.global_screen"),
    ("theta-ref-negative", "cost: {theta_ref: -1}\n", "cost.theta_ref"),
    ("expiry-negative-flat", "alternates_expire_s: -1\n", "bank.expire_s"),
    ("local-box-inf", "search: {local_box_xyz: .inf}\n", "search.local_box_xyz"),
    ("restarts-1e9", "global_restarts: 1e9\n", "search.global_restarts"),
    ("P-fractional", "cost: {P: 2.5}\n", "cost.P"),
    ("sigma-zero", "cost: {sigma: 0}\n", "cost.sigma"),
    ("unknown-key", "w42: 1\n", "unknown config key"),
    ("key-in-wrong-section", "cost: {global_restarts: 3}\n", "cost.global_restarts"),
    ("section-not-mapping", "cost: 5\n", "must be a mapping"),
    ("dp-two-numbers", "cost: {dp: [0.1, 0.1]}\n", "cost.dp"),
    ("dp-negative", "cost: {dp: [0.1, -0.1, 0.1]}\n", "cost.dp"),
    ("camera-width-zero", "cost: {camera: {width: 0}}\n", "cost.camera.width"),
    ("camera-unknown-key", "cost: {camera: {zoom: 2}}\n", "camera key"),
    ("weight-string", "cost: {w2: heavy}\n", "cost.w2"),
    ("weight-bool", "cost: {w3: true}\n", "cost.w3"),
    ("workspace-inverted", "search: {workspace_min: [0, 0, 3], workspace_max: [1, 1, 2]}\n", "workspace"),
    ("screen-above-restarts", "search: {global_restarts: 8, global_screen: 16}\n", "global_screen"),
    ("gain-negative", "pd: {k_h: -1}\n", "pd.k_h"),
    ("billion-laughs", BILLION_LAUGHS, "aliases"),
    ("top-level-list", "[1, 2]\n", "must be a mapping"),
    ("map-resolution-100000", "cost_map_resolution: 100000\n", "cost_map_resolution"),
    ("bank-keep-zero", "bank: {keep: 0}\n", "bank.keep"),
    ("local-iters-1e6", "search: {local_iters: 1000000}\n", "search.local_iters"),
    ("400-digit-int", "search: {global_restarts: " + "9" * 400 + "}\n", "digits"),
    ("5000-digit-hex-int", "search: {global_restarts: 0x" + "F" * 5000 + "}\n", "characters"),
    ("camera-integer-key", "cost: {camera: {1: 2, zoom: 3}}\n", "camera key"),
    ("repeated-key", "cost: {w1: 60}\ncost: {w2: 70}\n", "appears twice"),
    ("search-faster-than-local-step", "rates: {global_hz: 500}\n", "must not exceed rates.local_hz"),
    ("more-warm-starts-than-kept", "bank: {keep: 3, warm_starts: 4}\n", "must not exceed bank.keep"),
    ("set-as-key", "? !!set {a: null}\n: 1\n", "unhashable key"),
    # explicit tags PyYAML cannot construct raised KeyError / AttributeError / a bare ValueError
    ("tag-bool-maybe", "cost: {w1: !!bool maybe}\n", "tagged value"),
    ("tag-timestamp-x", "cost: {w1: !!timestamp x}\n", "tagged value"),
    ("tag-int-abc", "cost: {w1: !!int abc}\n", "tagged value"),
    ("top-level-zero", "0\n", "must be a mapping"),
    ("top-level-false", "false\n", "must be a mapping"),
    ("top-level-empty-list", "[]\n", "must be a mapping"),
    ("flat-and-nested-w1", "w1: 5\ncost: {w1: 7}\n", "given twice"),
    ("flat-and-nested-fx", "fx: 100\ncost: {camera: {fx: 200}}\n", "given twice"),  # the flat one had won
    ("sign-only-int-tag", "cost: {w1: !!int '-'}\n", "tagged value"),
]


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.parametrize("text,fragment", [c[1:] for c in CONFIGS], ids=[c[0] for c in CONFIGS])
def test_bad_config_files(tmp_path, text, fragment):
    path = tmp_path / "cfg.yaml"
    path.write_text(text)
    with pytest.raises(ValueError) as err:
        jv.Config.load_yaml(path)
    assert fragment in str(err.value) and str(path) in str(err.value)


def _ply(tmp_path, vertices: str):
    path = tmp_path / "cloud.ply"
    path.write_bytes(
        f"ply\nformat ascii 1.0\nelement vertex {vertices}\nproperty float x\nproperty float y\n"
        f"property float z\nend_header\n0 0 0\n".encode()
    )
    return path


def _write(tmp_path, name, data: bytes):
    path = tmp_path / name
    path.write_bytes(data)
    return path


def _npy(tmp_path, array, name="cloud.npy", **kw):
    path = tmp_path / name
    np.save(path, array, **kw)
    return path


def _binary_ply_with_a_list() -> bytes:
    """Three vertices with a list property: read as records without it, they came out as
    wrong points (a fault hunt), where open3d reads (1, 2, 3), (4, 5, 6), (7, 8, 9)."""
    import struct

    head = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
    head += b"property float z\nproperty list uchar float extra\nend_header\n"
    rows = (struct.pack("<3fB2f", 1 + 3 * i, 2 + 3 * i, 3 + 3 * i, 2, 0.5, 0.25) for i in range(3))
    return head + b"".join(rows)


CLOUDS = [
    ("empty-npy", lambda t: _npy(t, np.zeros((0, 3))), "empty"),
    ("nan-points", lambda t: _npy(t, np.array([[0, 0, 0], [np.nan, 0, 0.0]] * 10)), "NaN or infinite"),
    ("inf-points", lambda t: _npy(t, np.array([[0, 0, np.inf]] * 10)), "NaN or infinite"),
    ("two-columns", lambda t: _npy(t, np.zeros((10, 2))), "(N, 3)"),
    ("one-dimensional", lambda t: _npy(t, np.zeros(9)), "(N, 3)"),
    ("corrupt-npz", lambda t: _write(t, "cloud.npz", b"PK\x03\x04 definitely not a zip"), "unreadable"),
    ("random-bytes-npy", lambda t: _write(t, "cloud.npy", b"\x93NUMPY garbage"), "unreadable"),
    ("pickled-object", lambda t: _npy(t, np.array([{"a": 1}], dtype=object), allow_pickle=True), "unreadable"),
    ("npz-no-arrays", lambda t: (lambda p: (np.savez(p), p)[1])(t / "cloud.npz"), "no arrays"),
    ("ply-claims-2e9-vertices", lambda t: _ply(t, "2000000000"), "claims 2000000000 vertices"),
    ("ply-bad-count", lambda t: _ply(t, "many"), "bad vertex count"),
    ("unsupported-suffix", lambda t: _write(t, "cloud.las", b"x"), "unsupported format"),
    ("missing-file", lambda t: t / "none.ply", "file not found"),
    ("empty-ply", lambda t: _write(t, "cloud.ply", b""), "empty file"),
    # open3d's PLY reader aborts the whole process on a line of about 1 KiB (found by a fault hunt)
    (
        "ply-1100-byte-comment",
        lambda t: _write(
            t, "cloud.ply", _ply(t, "3").read_bytes().replace(b"ply\n", b"ply\ncomment " + b"x" * 1100 + b"\n", 1)
        ),
        "header line",
    ),
    (
        "ascii-ply-300-byte-number",
        lambda t: _write(t, "cloud.ply", _ply(t, "1").read_bytes().replace(b"0 0 0\n", b"0 0 " + b"0" * 300 + b"\n")),
        "ASCII PLY number",
    ),
    ("ply-no-end-header", lambda t: _write(t, "cloud.ply", b"ply\nformat ascii 1.0\nelement vertex 1\n"), "end_header"),
    ("points-beyond-1000-m", lambda t: _npy(t, np.array([[0, 0, 0.0]] * 10 + [[1e8, 0, 0]])), "beyond 1000 m"),
    ("float32-max-placeholder", lambda t: _npy(t, np.array([[3.4e38, 0, 0]] * 10)), "beyond 1000 m"),
    ("complex-npy", lambda t: _npy(t, np.ones((10, 3), complex)), "real numbers"),  # its imaginary part dropped
    ("bool-npy", lambda t: _npy(t, np.ones((10, 3), bool)), "real numbers"),
    ("binary-ply-list-in-vertex", lambda t: _write(t, "cloud.ply", _binary_ply_with_a_list()), "list property"),
]


@pytest.mark.parametrize("make,fragment", [c[1:] for c in CLOUDS], ids=[c[0] for c in CLOUDS])
def test_bad_clouds(tmp_path, make, fragment):
    path = make(tmp_path)
    with pytest.raises(CloudError) as err:
        load_cloud(path)
    assert fragment in str(err.value) and str(path) in str(err.value)


@pytest.mark.parametrize(
    "field,value",
    [
        ("voxel", 0.0),
        ("distance_threshold", float("nan")),
        ("min_plane_points", 0),
        ("fill_split", 1.5),
        ("cluster_eps", -1.0),
    ],
)
def test_bad_mapping_parameters(field, value):
    with pytest.raises(CloudError, match=f"'{field}'"):
        MappingParams(**{field: value})


@pytest.fixture(scope="module")
def planner(panel_scene):
    return jv.ViewpointPlanner(panel_scene, jv.Config.for_scene(panel_scene, jv.Config(global_restarts=32)))


Q0 = np.asarray(jv.load_scene(PANEL_SCENE).q0)
X0 = np.asarray(jv.load_scene(PANEL_SCENE).drone_start)
KEY = jax.random.PRNGKey(0)
PLANNER = [
    ("step-drone-3", lambda p: p.step(X0[:3], X0, Q0), r"\[x, y, z, yaw\]"),
    ("step-last-nan", lambda p: p.step(X0, [np.nan, 0, 0, 0], Q0), "last_command"),
    ("step-q-3-joints", lambda p: p.step(X0, X0, Q0[:3]), "7 joint angles"),
    ("step-q-8-joints", lambda p: p.step(X0, X0, np.zeros(8)), "7 joint angles"),
    ("step-q-k-by-2", lambda p: p.step(X0, X0, np.zeros((7, 2))), "7 joint angles"),
    ("step-keypoints-1", lambda p: p.step(X0, X0, keypoints=np.zeros((1, 3))), "keypoints"),
    ("step-q-and-keypoints", lambda p: p.step(X0, X0, Q0, keypoints=np.zeros((7, 3))), "exactly one"),
    ("step-no-arm", lambda p: p.step(X0, X0), "exactly one"),
    ("search-n-0", lambda p: p.search(KEY, X0, Q0, n=0), "positive integer"),
    ("search-n-negative", lambda p: p.search(KEY, X0, Q0, n=-3), "positive integer"),
    ("search-n-fractional", lambda p: p.search(KEY, X0, Q0, n=2.5), "positive integer"),
    ("search-k-0", lambda p: p.search(KEY, X0, Q0, k=0), "positive integer"),
    ("search-drone-nan", lambda p: p.search(KEY, [np.nan, 0, 1, 0], Q0), "finite"),
    ("search-q-3-joints", lambda p: p.search(KEY, X0, Q0[:3]), "7 joint angles"),
    ("cost-drone-nan", lambda p: p.cost([np.nan, 0, 1, 0], Q0), "finite"),
    ("cost-current-inf", lambda p: p.cost(X0, Q0, current=[0, np.inf, 1, 0]), "finite"),
    ("cost-q-nan", lambda p: p.cost(X0, np.full(7, np.nan)), "finite"),
    ("cost-map-resolution-0", lambda p: p.cost_map(Q0, resolution=0), "positive integer"),
    ("cost-volume-resolution-0", lambda p: p.cost_volume(Q0, resolution=0), "positive integer"),
    ("cost-map-resolution-30000", lambda p: p.cost_map(Q0, resolution=30000), "at most 4096"),
    ("cost-volume-resolution-2000", lambda p: p.cost_volume(Q0, resolution=2000), "at most 256"),
    ("search-n-1e9", lambda p: p.search(KEY, X0, Q0, n=10**9), "at most 65536"),
    ("set-planes-capacity", lambda p: p.set_planes(jv.Planes.empty(p.planes.capacity * 2)), "capacity"),
    ("set-planes-nan-centre", lambda p: p.set_planes(planes_with(p, center=(0, np.nan))), "row 0: center"),
    ("set-planes-zero-normal", lambda p: p.set_planes(planes_with(p, normal=(0, 0.0))), "row 0: normal"),
    ("set-planes-no-size", lambda p: p.set_planes(planes_with(p, half_size=(0, 0.0))), "half sizes"),
    ("set-planes-u-along-normal", lambda p: p.set_planes(planes_with(p, u=(0, p.planes.normal[0]))), "perpendicular"),
    # the analysis calls returned NaN maps, a scalar or a finite -1e6 for these (a fault hunt)
    ("cost-at-nan-positions", lambda p: p.cost_at(Q0, np.full((2, 3), np.nan)), "finite positions"),
    ("cost-at-positions-5", lambda p: p.cost_at(Q0, np.zeros(5)), r"\(\.\.\., 3\)"),
    ("cost-at-q-nan", lambda p: p.cost_at(np.full(7, np.nan), np.zeros((2, 3))), "finite arm state"),
    ("cost-map-z-nan", lambda p: p.cost_map(Q0, resolution=4, z=np.nan), "z must be finite"),
    ("cost-slice-y-inf", lambda p: p.cost_slice(Q0, resolution=4, y=np.inf), "y must be finite"),
    ("cost-map-q-nan", lambda p: p.cost_map(np.full(7, np.nan), resolution=4), "finite arm state"),
    ("keypoints-q-nan", lambda p: p.keypoints(np.full(7, np.nan)), "finite arm state"),
    ("clearance-q-nan", lambda p: p.clearance(X0[None], np.full(7, np.nan)), "finite arm state"),
    ("clearance-poses-8", lambda p: p.clearance(np.arange(8.0), Q0), r"\(N, 4\)"),
    ("clearance-poses-6", lambda p: p.clearance(np.arange(6.0), Q0), r"\(N, 4\)"),
]


def planes_with(planner, **rows):
    """The planner's padded planes with one entry of one field replaced: name=(row, value)."""
    ((name, (row, value)),) = rows.items()
    return dataclasses.replace(planner.planes, **{name: getattr(planner.planes, name).at[row].set(value)})


PLANES_IN_CODE = [  # a Plane built or replaced in user code is checked as a scene file's is
    ("centre-nan", {"center": (np.nan, 0.0, 0.5)}, "'center'"),
    ("size-inf", {"size": (np.inf, 1.0)}, "'size'"),
    ("thickness-nan", {"thickness": np.nan}, "'thickness'"),
    ("normal-zero", {"normal": (0.0, 0.0, 0.0)}, "'normal'"),
    ("size-negative", {"size": (-1.0, -1.0)}, "'size'"),
    ("u-along-normal", {"u": (0.0, 0.0, 1.0)}, "'u'"),
    ("centre-two-numbers", {"center": (0.0, 1.0)}, "'center'"),
]


@pytest.mark.parametrize("change,fragment", [c[1:] for c in PLANES_IN_CODE], ids=[c[0] for c in PLANES_IN_CODE])
def test_planes_made_in_code_are_checked(panel_scene, change, fragment):
    table = next(p for p in panel_scene.planes if abs(p.normal[2]) > 0.99)
    with pytest.raises(jv.SceneError, match=fragment):
        dataclasses.replace(table, **change)


def test_link_radii_must_match_the_arms_links(panel_scene):
    """Five radii for the Panda's six links used to fall back to robot_width for every link,
    silently; six give the configured hull."""
    five = jv.Config.for_scene(panel_scene, jv.Config(occlusion_model="cone", link_radii=(0.3,) * 5))
    with pytest.raises(ValueError, match="5 radii; this arm's polyline has 6 links"):
        jv.ViewpointPlanner(panel_scene, five).cost(X0, Q0)


@pytest.mark.parametrize("call,fragment", [c[1:] for c in PLANNER], ids=[c[0] for c in PLANNER])
def test_bad_planner_calls(planner, call, fragment):
    with pytest.raises(ValueError, match=fragment):
        call(planner)


def test_non_finite_step_input_holds_instead_of_raising(planner):
    res = planner.step_result([np.nan, 0, 1, 0], X0, Q0)  # the 100 Hz path never raises on a bad sample
    assert res.status is jv.Status.HELD_INPUT and np.array_equal(res.command, X0)


def _cli(argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse rejects an argument before any work
        rc = exc.code
    return rc, capsys.readouterr().err


CLI = [
    ("sim-max-seconds-0", ["sim", "--max-seconds", "0"], "--max-seconds"),
    ("sim-max-seconds-negative", ["sim", "--max-seconds", "-1"], "--max-seconds"),
    ("sim-max-seconds-nan", ["sim", "--max-seconds", "nan"], "--max-seconds"),
    ("sim-restarts-0", ["sim", "--restarts", "0"], "--restarts"),
    ("sim-restarts-1e9", ["sim", "--restarts", "1e9"], "--restarts"),
    ("sim-seed-negative", ["sim", "--seed", "-1"], "--seed"),
    ("sim-task-missing", ["sim", "--task", "missing_task.yaml"], "task file not found"),
    ("evaluate-seeds-0", ["evaluate", "--seeds", "0"], "--seeds"),
    ("evaluate-seeds-negative", ["evaluate", "--seeds", "-3"], "--seeds"),
    ("costmap-resolution-30000", ["costmap", "--resolution", "30000"], "--resolution"),
    ("costmap-resolution-0", ["costmap", "--resolution", "0"], "--resolution"),
    ("cost-drone-nan", ["cost", "--drone", "nan", "0", "1", "0"], "--drone"),
    ("cost-drone-three", ["cost", "--drone", "0", "1", "0"], "--drone"),
    ("planes-voxel-0", ["planes", "c.npy", "--voxel", "0"], "--voxel"),
    ("planes-threshold-inf", ["planes", "c.npy", "--threshold", "inf"], "--threshold"),
    ("characterize-settle-negative", ["characterize", "log.npz", "--settle", "-1"], "--settle"),
    ("cost-q-outside-limits", ["cost", "--q", "0", "-0.8", "0", "-2.4", "0", "1.6", "9"], "--q"),
    ("costmap-out-without-suffix", ["costmap", "--out", "mymap", "--resolution", "4"], "suffix"),
    ("sim-out-dot", ["sim", "--out", "."], "'.'"),
    ("cost-scene-empty-string", ["cost", "--scene", ""], "not found"),  # had meant the bundled scene
    ("cost-config-empty-string", ["cost", "--config", ""], "not found"),
]


@pytest.mark.parametrize("argv,fragment", [c[1:] for c in CLI], ids=[c[0] for c in CLI])
def test_bad_cli_arguments_exit_2_before_any_work(tmp_path, monkeypatch, capsys, argv, fragment):
    monkeypatch.chdir(tmp_path)
    rc, err = _cli(argv, capsys)
    assert rc == 2 and fragment in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # nothing was written


def test_bad_files_through_the_cli_exit_2(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "laughs.yaml").write_text(BILLION_LAUGHS)
    (tmp_path / "deep.yaml").write_text(DEEP)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    np.save(tmp_path / "one.npy", np.zeros((3, 4)))
    for argv, fragment in (
        (["sim", "--task", "laughs.yaml"], "aliases"),
        (["cost", "--scene", "deep.yaml"], "nesting"),
        (["planes", "bad.npz"], "unreadable"),
        (["characterize", "bad.npz"], "npz archive"),
        (["characterize", "one.npy"], "not a single .npy array"),
    ):
        rc, err = _cli(argv, capsys)
        assert rc == 2 and fragment in err and "Traceback" not in err, (argv, err)


def test_a_plane_within_the_unit_tolerance_also_passes_set_planes(panel_scene):
    """normal and u may each be 1e-3 off unit length; v = normal x u is then up to 2e-3 off,
    and `Planes.check` (set_planes) must take what `check_plane` (the planner) took."""
    s = 1.0009
    skew = jv.Plane("skew", (0.0, -1.0, 0.5), (0.0, s, 0.0), (s, 0.0, 0.0), (1.0, 1.0))
    scene = dataclasses.replace(panel_scene, planes=(*panel_scene.planes, skew))
    planner = jv.ViewpointPlanner(scene)
    planner.set_planes(scene)
    assert planner.planes.count == len(scene.planes)


def test_ik_refuses_a_goal_that_is_not_a_rotation():
    """Zeros, 2R, -R or a mirror gave finite joint commands toward a meaningless orientation."""
    from jaxview.ik import IK

    ik = IK()
    p = np.array([0.5, 0.0, 0.5])
    for bad in (np.zeros((3, 3)), 2 * np.eye(3), -np.eye(3), np.diag([1.0, 1.0, -1.0])):
        with pytest.raises(ValueError, match="not a rotation matrix"):
            ik.solve(Q0, p, bad)
    with pytest.raises(ValueError, match="goal rotation 1 is not a rotation"):
        ik.solve_goals(Q0, np.stack([p, p]), np.stack([np.eye(3), -np.eye(3)]))


def test_a_log_whose_arrays_would_decompress_to_gbs_is_refused_from_its_header(tmp_path):
    """A 350 KB npz held 5 million rows: it was decompressed (about 1 GB) before the row limit."""
    import zipfile

    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, shape in (("t", (4_000_000,)), ("command", (4_000_000, 4)), ("drone", (4_000_000, 4))):
            with z.open(name + ".npy", "w", force_zip64=True) as f:
                np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False, "shape": shape})
                f.write(bytes(1 << 16))  # the header is what is read: the data need not be there
    from jaxview.sim.characterize import characterize_log

    with pytest.raises(ValueError, match="'command' holds 16000000 numbers"):
        characterize_log(path)
    wide = tmp_path / "wide.npz"  # few elements of a wide dtype: 100 MB in one (a review of the check above)
    np.savez_compressed(wide, t=np.zeros(1), command=np.zeros(1, "V100000000"), drone=np.zeros((1, 4)))
    with pytest.raises(ValueError, match="'command' holds 100000000 bytes"):
        characterize_log(wide)


def test_a_truncated_recording_is_a_clear_error(tmp_path):
    """rerun's reader raised RuntimeError lazily, while streaming: `replay --summary` printed a traceback."""
    import rerun as rr

    from jaxview.viz import replay

    rec = rr.RecordingStream("jaxview-test")
    rec.save(str(tmp_path / "ok.rrd"))
    for i in range(200):
        rec.set_time("sim_time", duration=i * 0.01)
        rec.log("series", rr.Scalars(float(i)))
        rec.log("points", rr.Points3D(np.random.default_rng(i).normal(size=(50, 3))))
    rec.flush()
    rec.disconnect()
    data = (tmp_path / "ok.rrd").read_bytes()
    assert replay.summary(tmp_path / "ok.rrd")["entities"]
    (tmp_path / "cut.rrd").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="cannot read it as a rerun recording"):
        replay.summary(tmp_path / "cut.rrd")


def test_evaluate_checks_every_task_file_before_any_run(tmp_path, monkeypatch):
    """A bad task3.yaml was found only after the task 1 and 2 runs (80 at the default seeds)."""
    from jaxview.sim import evaluate

    tasks = tmp_path / "tasks"
    tasks.mkdir()
    for name in ("task1", "task2"):
        text = (PANEL_SCENE.parent.parent / "tasks" / f"{name}.yaml").read_text()
        (tasks / f"{name}.yaml").write_text(text.replace("../scenes/", str(PANEL_SCENE.parent) + "/"))
    (tasks / "task3.yaml").write_text("name: task3\nsteps: 5\n")
    calls = []
    monkeypatch.setattr(evaluate, "run_sim", lambda *a, **k: calls.append(a))
    with pytest.raises(TaskError, match="task3.yaml"):
        evaluate.evaluate(tasks, tmp_path / "out", seeds=1)
    assert calls == [] and not (tmp_path / "out").exists()


def test_config_sections_of_the_wrong_type_are_named():
    with pytest.raises(ValueError, match="cost must be a CostParams"):
        jv.Config(cost=5)
    with pytest.raises(ValueError, match="camera must be a jaxview.camera.Camera"):
        jv.Config(camera={"fx": 1.0})


def test_a_transition_holds_its_waypoint_on_a_non_finite_pose():
    """A NaN pose compared as 'not far' from every waypoint: the move skipped to its end, done."""
    from jaxview.alternates import Transition

    tr = Transition(np.array([[0.0, 0, 1, 0], [1.0, 0, 1, 0], [2.0, 0, 1, 0]]))
    np.testing.assert_array_equal(tr.advance(np.full(4, np.nan)), [0.0, 0, 1, 0])
    assert tr.index == 0 and not tr.done


def test_a_non_finite_sensor_position_is_refused():
    """extract_planes(sensor=(nan,)*3) oriented its normals at random, silently (a fault hunt)."""
    from jaxview.mapping import extract_planes

    pts = np.random.default_rng(0).uniform(-1, 1, (200, 3)) * [1, 1, 0]
    for sensor in ((np.nan,) * 3, (0.0, 0.0), (0.0, np.inf, 1.0)):
        with pytest.raises(CloudError, match="sensor position"):
            extract_planes(pts, sensor=sensor)


def test_unreadable_npz_members_are_named_with_their_file(tmp_path):
    """numpy's own ValueErrors (a pickled member, truncated data) passed through unnamed."""
    from jaxview.sim.characterize import characterize_log, characterize_rc

    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, command=np.array([{"a": 1}] * 4, dtype=object), drone=np.zeros((4, 4)), t=np.arange(4.0))
    with pytest.raises(ValueError, match="pickled.npz.*'command'"):
        characterize_log(pickled)
    complex_rc = tmp_path / "rc.npz"
    np.savez(complex_rc, t=np.arange(4.0), rc=np.ones((4, 4), complex), drone=np.zeros((4, 4)))
    with pytest.raises(ValueError, match="rc.npz: array 'rc' must hold real numbers"):
        characterize_rc(complex_rc)


def test_an_arm_model_with_too_few_joints_is_named(tmp_path):
    from jaxview.arm import KEYPOINT_SITES, Arm

    sites = "".join(f'<site name="{n}" pos="0 0 {0.1 * i}"/>' for i, n in enumerate(KEYPOINT_SITES))
    xml = (
        '<mujoco><worldbody><body name="a"><joint name="j1" type="hinge" range="-1 1"/><geom size="0.05"/>'
        f'<body name="b" pos="0 0 0.3"><joint name="j2" type="hinge" range="-1 1"/><geom size="0.05"/>{sites}'
        "</body></body></worldbody></mujoco>"
    )
    (tmp_path / "arm2.xml").write_text(xml)
    with pytest.raises(ValueError, match="arm2.xml: the model has 2 joints"):
        Arm(tmp_path / "arm2.xml", backend="mjx")


def test_a_drone_start_outside_the_workspace_is_refused_before_the_scene_is_written(tmp_path, capsys):
    """`jaxview planes --drone-start` on the floor wrote a scene that load_scene refused."""
    from jaxview.scan import box_faces, synthetic_scan

    points, _ = synthetic_scan(box_faces("box", [1.0, 0.0, 0.6], [0.3, 0.3, 0.3]), [[0.0, 0.0, 1.0]], density=800)
    np.save(tmp_path / "c.npy", points)
    out = tmp_path / "s.yaml"
    rc, err = _cli(["planes", str(tmp_path / "c.npy"), "-o", str(out), "--drone-start", "1.5", "0", "0", "3.1"], capsys)
    assert rc == 2 and "--drone-start" in err and not out.exists()


def test_synthetic_scan_refuses_bad_arguments():
    from jaxview.scan import box_faces, synthetic_scan

    faces = box_faces("box", [1.0, 0.0, 0.6], [0.3, 0.3, 0.3])
    for kwargs, fragment in (
        ({"origins": [[np.nan, 0.0, 1.0]]}, "origins"),  # had turned occlusion off
        ({"origins": []}, "origins"),
        ({"origins": [[0.0, 0.0, 1.0]], "density": -5.0}, "density"),  # had given one point per rectangle
        ({"origins": [[0.0, 0.0, 1.0]], "dropout": 1.0}, "dropout"),
    ):
        with pytest.raises(ValueError, match=fragment):
            synthetic_scan(faces, **kwargs)
    with pytest.raises(ValueError, match="no planes"):
        synthetic_scan([], [[0.0, 0.0, 1.0]])


@pytest.mark.parametrize("name", [".", "", "x/.."])
def test_an_output_named_dot_is_refused_before_the_run(tmp_path, monkeypatch, name):
    """``sim --out . --force`` failed at the end, throwing the run away (renaming "." is refused)."""
    from jaxview.outputs import OutputError, atomic_dir

    monkeypatch.chdir(tmp_path)
    with pytest.raises(OutputError, match="not '.' or '..'"), atomic_dir(name, True):
        pass
