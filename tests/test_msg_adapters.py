"""msg_adapters: numpy <-> ROS 2 messages, and our CDR bytes against rclpy's, with no middleware.

Fast DDS leaves alignment padding uninitialised, so byte comparisons mask the padding runs our
writer records (and check ours are zero); every other byte must be identical. Our bytes are also
deserialized with rclpy and compared field by field.
"""

import subprocess
import sys

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from hypothesis import given, HealthCheck, settings, strategies as st
from hypothesis.extra import numpy as hnp
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2, PointField
from shape_msgs.msg import Mesh, MeshTriangle
from visualization_msgs.msg import Marker

import msg_adapters as ma
from msg_adapters import cdr

FRAME_IDS = ["", "a", "ab", "abc", "abcd", "world", "é", "世界/tool_0", "caf\u00e9\U0001f600x"]
SIZES = [(0, 0), (1, 1), (3, 1), (3, 2), (5, 3), (7, 7), (2, 5)]  # (vertices, triangles)


@pytest.fixture
def writers(monkeypatch):
    """Every CdrWriter the adapters create, so tests can read its padding runs."""
    made = []

    class Recording(cdr.CdrWriter):
        __slots__ = ()

        def __init__(self):
            super().__init__()
            made.append(self)

    for module in (ma.mesh, ma.marker, ma.pointcloud):
        monkeypatch.setattr(module, "CdrWriter", Recording)
    return made


def random_mesh(rng, n, m):
    V = rng.normal(size=(n, 3)) * 10.0
    F = rng.integers(0, n, size=(m, 3)) if n else np.zeros((0, 3), dtype=np.int64)
    return V, F


def assert_matches_rclpy(ours: bytes, msg, writer: cdr.CdrWriter):
    ref = serialize_message(msg)
    assert isinstance(ours, bytes)
    assert len(ours) == len(ref)
    assert ours[:4] == b"\x00\x01\x00\x00"
    pad = np.zeros(len(ours), dtype=bool)
    for offset, length in writer.padding:
        assert length < 8
        pad[offset : offset + length] = True
    a, b = np.frombuffer(ours, np.uint8), np.frombuffer(ref, np.uint8)
    assert np.array_equal(a[~pad], b[~pad]), f"first differing byte at {np.flatnonzero((a != b) & ~pad)[:5]}"
    assert not a[pad].any()
    assert deserialize_message(ours, type(msg)) == msg


# --- CDR bytes == rclpy serialize_message(object path) -----------------------------------------


@pytest.mark.parametrize("n,m", SIZES)
def test_mesh_cdr_matches_rclpy(writers, rng, n, m):
    V, F = random_mesh(rng, n, m)
    assert_matches_rclpy(ma.mesh_cdr(V, F), ma.mesh_msg(V, F), writers[-1])


@pytest.mark.parametrize("n,m", SIZES)
@pytest.mark.parametrize("frame_id", FRAME_IDS)
def test_pointcloud2_cdr_matches_rclpy(writers, rng, n, m, frame_id):
    V, _ = random_mesh(rng, n, m)
    stamp = 1234.5 + n * 1e-3
    ours = ma.pointcloud2_cdr(V, stamp, frame_id)
    assert_matches_rclpy(ours, ma.pointcloud2_msg(V, stamp, frame_id), writers[-1])
    cloud = deserialize_message(ours, PointCloud2)
    assert (cloud.height, cloud.width, cloud.point_step, cloud.row_step) == (1, n, 12, 12 * n)
    assert [(f.name, f.offset, f.datatype, f.count) for f in cloud.fields] == [
        ("x", 0, PointField.FLOAT32, 1), ("y", 4, PointField.FLOAT32, 1), ("z", 8, PointField.FLOAT32, 1)
    ]
    assert cloud.is_dense and not cloud.is_bigendian
    assert cloud.header.frame_id == frame_id


@pytest.mark.parametrize("n,m", SIZES)
@pytest.mark.parametrize("frame_id", FRAME_IDS)
def test_marker_cdr_matches_rclpy(writers, rng, n, m, frame_id):
    V, F = random_mesh(rng, n, m)
    kw = dict(color=(0.1, 0.2, 0.3, 0.5), stamp=Time(sec=7, nanosec=5), frame_id=frame_id, ns=frame_id[::-1])
    kw["marker_id"] = -3
    ours = ma.marker_cdr(V, F, **kw)
    assert_matches_rclpy(ours, ma.marker_msg(V, F, **kw), writers[-1])
    marker = deserialize_message(ours, Marker)
    assert marker.type == Marker.TRIANGLE_LIST and marker.action == Marker.ADD
    assert marker.pose.orientation.w == 1.0 and marker.scale.x == 1.0
    assert len(marker.points) == 3 * m


def test_empty_sequences_are_not_aligned():
    # No valid adapter output has an empty float64 sequence at an offset that is 4 mod 8, so test
    # the writer on a Mesh of 1 triangle and 0 vertices: Fast DDS pads nothing for no float64s.
    w = cdr.CdrWriter()
    w.sequence(np.zeros((1, 3), "<u4"))
    w.sequence(np.zeros((0, 3), "<f8"))
    assert_matches_rclpy(w.getvalue(), Mesh(triangles=[MeshTriangle()]), w)
    assert len(w.getvalue()) == 4 + 4 + 12 + 4 and not w.padding
    w.scalar("?", True)
    w.sequence(np.zeros(1, "<f8"))  # and a non-empty one is aligned: 3 + 4 bytes of padding
    assert w.padding == [(25, 3), (32, 4)]  # absolute offsets, header included
    assert ma.mesh_cdr(np.empty((0, 3)), []) == b"\x00\x01\x00\x00" + bytes(8)


# --- round trips ---------------------------------------------------------------------------------


@pytest.mark.parametrize("n,m", SIZES)
def test_mesh_round_trip(rng, n, m):
    V, F = random_mesh(rng, n, m)
    V2, F2 = ma.mesh_from_cdr(ma.mesh_cdr(V, F))
    assert np.array_equal(V2, V) and np.array_equal(F2, F)
    assert V2.dtype == np.float64 and F2.dtype == np.int64 and V2.shape == (n, 3) and F2.shape == (m, 3)
    V3, F3 = ma.mesh_from_msg(ma.mesh_msg(V, F))
    assert np.array_equal(V3, V) and np.array_equal(F3, F)
    # rclpy's bytes (with its uninitialised padding) decode the same
    V4, F4 = ma.mesh_from_cdr(serialize_message(ma.mesh_msg(V, F)))
    assert np.array_equal(V4, V) and np.array_equal(F4, F)


@pytest.mark.parametrize("n", [0, 1, 2, 5, 100])
def test_pointcloud2_round_trip(rng, n):
    V = rng.normal(size=(n, 3))
    want = V.astype(np.float32).astype(np.float64)
    assert np.array_equal(ma.pointcloud2_points(ma.pointcloud2_cdr(V, 1.0, "w")), want)
    assert np.array_equal(ma.pointcloud2_points(ma.pointcloud2_msg(V, 1.0, "w")), want)
    assert np.array_equal(ma.pointcloud2_points(serialize_message(ma.pointcloud2_msg(V))), want)
    assert np.allclose(ma.pointcloud2_points(ma.pointcloud2_cdr(V)), V, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("big", [False, True])
def test_pointcloud2_points_reads_other_layouts(rng, big):
    # 2 rows of 3 points; x, y, z as float64 in a 40-byte point, 8 spare bytes per row.
    pts = rng.normal(size=(2, 3, 3))
    rec = np.zeros((2, 3), dtype=np.dtype({"names": ["z", "x", "y"], "formats": [">f8" if big else "<f8"] * 3,
                                          "offsets": [0, 16, 24], "itemsize": 40}))
    rec["x"], rec["y"], rec["z"] = pts[..., 0], pts[..., 1], pts[..., 2]
    rows = np.zeros((2, 3 * 40 + 8), dtype=np.uint8)
    rows[:, :120] = rec.view(np.uint8).reshape(2, 120)
    cloud = PointCloud2(height=2, width=3, is_bigendian=big, point_step=40, row_step=128, data=rows.tobytes())
    cloud.fields = [PointField(name="intensity", offset=8, datatype=PointField.UINT8, count=1)] + [
        PointField(name=c, offset=o, datatype=PointField.FLOAT64, count=1) for c, o in (("z", 0), ("x", 16), ("y", 24))
    ]
    assert np.array_equal(ma.pointcloud2_points(cloud), pts.reshape(6, 3))
    assert np.array_equal(ma.pointcloud2_points(serialize_message(cloud)), pts.reshape(6, 3))


@pytest.mark.parametrize("n,m", SIZES)
def test_marker_round_trip(rng, n, m):
    V, F = random_mesh(rng, n, m)
    kw = dict(color=(1.0, 0.5, 0.25, 1.0), stamp=12.75, frame_id="é", ns="surface", marker_id=4)
    from_cdr = ma.marker_triangles_from_cdr(ma.marker_cdr(V, F, **kw))
    for got in (from_cdr, ma.marker_triangles_from_msg(ma.marker_msg(V, F, **kw))):
        assert np.array_equal(got.triangles, V[F])
        assert got.triangles.shape == (m, 3, 3)
        assert np.array_equal(got.color, np.float32([1.0, 0.5, 0.25, 1.0]))
        assert (got.stamp, got.frame_id, got.ns, got.marker_id) == (12.75, "é", "surface", 4)


@pytest.mark.parametrize("frame_id", FRAME_IDS)
@pytest.mark.parametrize("stamp", [0.0, 1.25, 1_700_000_000.123456, -0.5])
def test_pose_round_trip(frame_id, stamp):
    p, q = np.array([0.1, -2.0, 3e-3]), np.array([0.0, 0.0, 2.0, 0.0])  # non-unit passes through
    msg = ma.pose_stamped_msg(p, q, stamp, frame_id)
    assert deserialize_message(serialize_message(msg), PoseStamped) == msg
    p2, q2, t2, f2 = ma.pose_from_msg(msg)
    assert np.array_equal(p2, p) and np.array_equal(q2, q) and f2 == frame_id
    assert abs(t2 - stamp) < 1e-6 and 0 <= msg.header.stamp.nanosec < 10**9


def test_stamp_conversion():
    assert ma._arrays.stamp_parts(1.25) == (1, 250_000_000)
    assert ma._arrays.stamp_parts(-0.5) == (-1, 500_000_000)
    assert ma._arrays.stamp_parts(2.9999999999) == (3, 0)
    assert ma._arrays.stamp_parts(Time(sec=5, nanosec=7)) == (5, 7)
    msg = ma.pose_stamped_msg([0, 0, 0], [0, 0, 0, 0], Time(sec=5, nanosec=7))
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (5, 7)


def test_wrench_round_trip():
    f, t = np.array([1.0, -2.5, 0.0]), np.array([0.0, 1e-3, np.nan])  # NaN passes: the node decides
    msg = ma.wrench_stamped_msg(f, t, 3.5, "tool")
    f2, t2, stamp, frame = ma.wrench_from_msg(msg)
    assert np.array_equal(f2, f) and np.array_equal(t2, t, equal_nan=True) and (stamp, frame) == (3.5, "tool")
    assert ma.wrench_stamped_msg([0, 0, 0], [0, 0, 0]).header.frame_id == ""


@pytest.mark.parametrize("n", [0, 1, 2, 9])
def test_polygon_round_trip(rng, n):
    pts = rng.normal(size=(n, 3))
    msg = ma.polygon_stamped_msg(pts, 2.0, "base")
    got, frame = ma.polyline_from_msg(msg)
    assert got.shape == (n, 3) and got.dtype == np.float64 and frame == "base"
    assert np.array_equal(got, pts.astype(np.float32).astype(np.float64))


def test_pose_is_valid():
    assert ma.pose_is_valid([0, 0, 0], [0, 0, 0, 1]) == (True, "")
    assert ma.pose_is_valid([0, 0, 0], [0, 0, 0.6, 0.8])[0]
    for p, q, word in [
        ([0, 0, np.nan], [0, 0, 0, 1], "position"),
        ([0, 0, 0], [0, np.inf, 0, 1], "quaternion"),
        ([0, 0, 0], [0, 0, 0, 0], "zero"),
        ([0, 0, 0], [0, 0, 0, 1.1], "norm"),
        ([0, 0], [0, 0, 0, 1], "position"),
        ([0, 0, 0], [0, 0, 1], "quaternion"),
    ]:
        ok, reason = ma.pose_is_valid(p, q)
        assert not ok and word in reason
    assert ma.pose_is_valid([0, 0, 0], [0, 0, 0, 1.1], tol=0.2)[0]


# --- errors name the argument --------------------------------------------------------------------

V3 = np.zeros((3, 3))
F1 = np.array([[0, 1, 2]])


@pytest.mark.parametrize("encode", [ma.mesh_cdr, ma.mesh_msg, ma.marker_cdr, ma.marker_msg])
@pytest.mark.parametrize(
    "V,F,word",
    [
        (np.zeros((3, 2)), F1, "vertices"),
        (np.zeros(9), F1, "vertices"),
        (np.array([[0, 0, np.nan], [0, 0, 0], [0, 0, 0]]), F1, "finite"),
        (np.array([[0, 0, np.inf], [0, 0, 0], [0, 0, 0]]), F1, "finite"),
        ("abc", F1, "vertices"),
        (V3, np.array([[0, 1, 2, 0]]), "faces"),
        (V3, np.array([[0.0, 1.0, 2.0]]), "integer"),
        (V3, np.array([[0, 1, 3]]), r"\[0, 3\)"),
        (V3, np.array([[0, -1, 2]]), "faces"),
        (np.empty((0, 3)), F1, "faces"),
    ],
)
def test_bad_mesh_input(encode, V, F, word):
    with pytest.raises(ValueError, match=word):
        encode(V, F)


@pytest.mark.parametrize("encode", [ma.pointcloud2_cdr, ma.pointcloud2_msg])
def test_bad_pointcloud_input(encode):
    with pytest.raises(ValueError, match="vertices"):
        encode(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="finite"):
        encode(np.array([[np.nan, 0, 0]]))
    with pytest.raises(ValueError, match="float32"):
        encode(np.array([[1e39, 0, 0]]))
    with pytest.raises(ValueError, match="frame_id"):
        encode(V3, 0.0, "a\x00b")
    with pytest.raises(ValueError, match="frame_id"):
        encode(V3, 0.0, 5)
    with pytest.raises(ValueError, match="stamp"):
        encode(V3, float("nan"))
    with pytest.raises(ValueError, match="stamp"):
        encode(V3, 2.0**40)
    with pytest.raises(ValueError, match="stamp"):
        encode(V3, "now")


def test_bad_other_input():
    with pytest.raises(ValueError, match="color"):
        ma.marker_cdr(V3, F1, color=(1, 0, 0))
    with pytest.raises(ValueError, match="marker_id"):
        ma.marker_cdr(V3, F1, marker_id=2**31)
    with pytest.raises(ValueError, match="ns"):
        ma.marker_msg(V3, F1, ns="a\x00")
    with pytest.raises(ValueError, match="position"):
        ma.pose_stamped_msg([0, 0], [0, 0, 0, 1])
    with pytest.raises(ValueError, match="quaternion"):
        ma.pose_stamped_msg([0, 0, 0], [0, 0, 1])
    with pytest.raises(ValueError, match="force"):
        ma.wrench_stamped_msg([0, 0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match="torque"):
        ma.wrench_stamped_msg([0, 0, 0], np.zeros((3, 1)))
    with pytest.raises(ValueError, match="points"):
        ma.polygon_stamped_msg(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="points"):
        ma.polygon_stamped_msg([[0, 0, np.nan]])
    assert isinstance(ma.AdapterError("x"), ValueError)


def test_bad_bytes():
    good = ma.mesh_cdr(V3, F1)
    with pytest.raises(ValueError, match="header"):
        ma.mesh_from_cdr(b"\x00\x01")
    with pytest.raises(ValueError, match="encapsulation"):
        ma.mesh_from_cdr(b"\x00\x00" + good[2:])
    with pytest.raises(ValueError, match="truncated"):
        ma.mesh_from_cdr(good[:-1])
    with pytest.raises(ValueError, match="bytes-like"):
        ma.mesh_from_cdr("text")
    bad = bytearray(good)
    bad[8:12] = (7).to_bytes(4, "little")  # triangle indexes vertex 7 of 3
    with pytest.raises(ValueError, match="vertex 7"):
        ma.mesh_from_cdr(bytes(bad))
    cube = Marker(type=Marker.CUBE)
    with pytest.raises(ValueError, match="TRIANGLE_LIST"):
        ma.marker_triangles_from_cdr(serialize_message(cube))
    with pytest.raises(ValueError, match="TRIANGLE_LIST"):
        ma.marker_triangles_from_msg(cube)
    two = Marker(type=Marker.TRIANGLE_LIST)
    two.points = ma.marker_msg(V3, F1).points[:2]
    with pytest.raises(ValueError, match="multiple of 3"):
        ma.marker_triangles_from_cdr(serialize_message(two))
    cloud = ma.pointcloud2_msg(V3)
    cloud.fields = cloud.fields[:2]
    with pytest.raises(ValueError, match="z"):
        ma.pointcloud2_points(cloud)
    cloud = ma.pointcloud2_msg(V3)
    cloud.fields[1].datatype = PointField.INT32
    with pytest.raises(ValueError, match="datatype"):
        ma.pointcloud2_points(serialize_message(cloud))
    cloud = ma.pointcloud2_msg(V3)
    cloud.width = 4
    with pytest.raises(ValueError, match="layout"):
        ma.pointcloud2_points(cloud)


def test_import_is_light():
    code = "import sys, msg_adapters; print(sorted({'rclpy', 'warp', 'gfem_sim'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# --- properties ----------------------------------------------------------------------------------


@st.composite
def meshes(draw, max_vertices=12, max_faces=12):
    n = draw(st.integers(0, max_vertices))
    coords = st.floats(-1e30, 1e30, allow_nan=False, width=64)
    V = draw(hnp.arrays(np.float64, (n, 3), elements=coords))
    m = draw(st.integers(0, max_faces)) if n else 0
    F = draw(hnp.arrays(np.int64, (m, 3), elements=st.integers(0, max(n - 1, 0))))
    return V, F


PROPERTY = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
FRAMES = st.text(alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=9)


@PROPERTY
@given(meshes(), FRAMES)
def test_property_round_trips_and_rclpy(writers, mesh, frame_id):
    V, F = mesh
    data = ma.mesh_cdr(V, F)
    V2, F2 = ma.mesh_from_cdr(data)
    assert np.array_equal(V2, V) and np.array_equal(F2, F)
    assert_matches_rclpy(data, ma.mesh_msg(V, F), writers[-1])
    cloud = ma.pointcloud2_cdr(V, 0.0, frame_id)
    assert np.array_equal(ma.pointcloud2_points(cloud), V.astype(np.float32).astype(np.float64))
    assert_matches_rclpy(cloud, ma.pointcloud2_msg(V, 0.0, frame_id), writers[-1])
    marker = ma.marker_cdr(V, F, frame_id=frame_id, ns=frame_id)
    got = ma.marker_triangles_from_cdr(marker)
    assert np.array_equal(got.triangles, V[F]) and got.frame_id == frame_id
    assert_matches_rclpy(marker, ma.marker_msg(V, F, frame_id=frame_id, ns=frame_id), writers[-1])


DECODERS = [ma.mesh_from_cdr, ma.pointcloud2_points, ma.marker_triangles_from_cdr]


def _decode_or_value_error(data):
    for decode in DECODERS:
        try:
            decode(data)
        except ValueError:
            pass  # any other exception fails the test


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_property_random_bytes(data):
    _decode_or_value_error(data)
    _decode_or_value_error(b"\x00\x01\x00\x00" + data)


@settings(max_examples=200, deadline=None)
@given(meshes(max_vertices=5, max_faces=5), st.data())
def test_property_corrupted_messages(mesh, data):
    V, F = mesh
    for good in (ma.mesh_cdr(V, F), ma.pointcloud2_cdr(V, 1.0, "f"), ma.marker_cdr(V, F, frame_id="f")):
        cut = data.draw(st.integers(0, len(good)))
        _decode_or_value_error(good[:cut])
        pos = data.draw(st.integers(4, len(good) - 1))
        flipped = bytearray(good)
        flipped[pos] ^= data.draw(st.integers(1, 255))
        _decode_or_value_error(bytes(flipped))
