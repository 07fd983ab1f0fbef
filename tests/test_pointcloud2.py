"""PointCloud2 codec: round trips, layouts (FLOAT64, offsets, padding, endianness), colours, errors.

Hand-built messages are packed point by point with ``struct`` (an encoder independent of
the numpy structured-dtype code under test).
"""

from __future__ import annotations

import struct
from types import SimpleNamespace

import numpy as np
import pytest

from voxslam.core.errors import DatasetError, PointCloud2Error
from voxslam.data.pointcloud2 import (
    DecodedCloud,
    decode_pointcloud2,
    encode_pointcloud2,
    pack_rgb,
    stamp_to_sec_nanosec,
    unpack_rgb,
)

STRUCT_CODES = {1: "b", 2: "B", 3: "h", 4: "H", 5: "i", 6: "I", 7: "f", 8: "d"}


def make_msg(fields, values, *, height=1, point_step, row_pad=0, big=False, stamp=(12, 500_000_000),
             frame_id="cam"):
    """A PointCloud2-like object: ``fields`` = [(name, offset, datatype)], ``values`` = one
    dict per point (row-major), packed with struct; ``row_pad`` extra bytes per row."""
    width = len(values) // height
    order = ">" if big else "<"
    row_step = width * point_step + row_pad
    data = bytearray(height * row_step)
    for i, point in enumerate(values):
        row, col = divmod(i, width)
        base = row * row_step + col * point_step
        for name, offset, datatype in fields:
            if name in point:
                struct.pack_into(order + STRUCT_CODES[datatype], data, base + offset, point[name])
    return SimpleNamespace(
        header=SimpleNamespace(stamp=SimpleNamespace(sec=stamp[0], nanosec=stamp[1]), frame_id=frame_id),
        height=height, width=width,
        fields=[SimpleNamespace(name=n, offset=o, datatype=d, count=1) for n, o, d in fields],
        is_bigendian=big, point_step=point_step, row_step=row_step, data=bytes(data), is_dense=False,
    )


def xyz_values(rng, n):
    return [{"x": float(a), "y": float(b), "z": float(c)} for a, b, c in rng.normal(size=(n, 3))]


# ------------------------------------------------------------------ round trips
def test_round_trip_unorganized_with_colors():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(50, 3)) * 3
    cols = rng.random((50, 3))
    msg = encode_pointcloud2(pts, cols, stamp=1700000000.25, frame_id="camera")
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, 50, 16, 800)
    assert [f.name for f in msg.fields] == ["x", "y", "z", "rgb"]
    assert msg.is_dense
    out = decode_pointcloud2(msg)
    assert isinstance(out, DecodedCloud)
    assert out.points.dtype == np.float64 and out.points.shape == (50, 3)
    np.testing.assert_array_equal(out.points, pts.astype(np.float32).astype(np.float64))
    assert np.abs(out.colors - cols).max() <= 0.5 / 255 + 1e-12
    assert out.pixels is None and out.image_shape is None and out.intensity is None
    assert out.stamp == pytest.approx(1700000000.25, abs=1e-6)
    assert out.frame_id == "camera"


def test_round_trip_organized_keeps_nan_in_message_and_pixel_indices():
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(4, 5, 3))
    pts[0, 1] = np.nan
    pts[2, 3, 2] = np.inf
    pts[3, 4, 0] = np.nan
    msg = encode_pointcloud2(pts, None, stamp=3.0, frame_id="cam")
    assert (msg.height, msg.width) == (4, 5) and not msg.is_dense
    raw = np.frombuffer(bytes(msg.data), dtype="<f4").reshape(4, 5, 3)
    assert np.isnan(raw[0, 1]).all()  # invalid pixels are stored, as NaN
    out = decode_pointcloud2(msg)
    expected_pixels = np.array([i for i in range(20) if i not in (1, 13, 19)])
    np.testing.assert_array_equal(out.pixels, expected_pixels)
    assert out.pixels.dtype == np.int64
    assert out.image_shape == (4, 5)
    np.testing.assert_allclose(out.points, pts.reshape(-1, 3)[expected_pixels], rtol=1e-6)
    assert np.isfinite(out.points).all() and out.colors is None


def test_round_trip_through_rosbags_serialization_ros2_and_ros1():
    from rosbags.typesys import Stores, get_typestore

    rng = np.random.default_rng(3)
    pts = rng.normal(size=(3, 4, 3))
    pts[1, 1] = np.nan
    cols = rng.random((3, 4, 3))
    for store_name, ser, deser in ((Stores.ROS2_HUMBLE, "serialize_cdr", "deserialize_cdr"),
                                   (Stores.ROS1_NOETIC, "serialize_ros1", "deserialize_ros1")):
        store = get_typestore(store_name)
        msg = encode_pointcloud2(pts, cols, stamp=5.5, frame_id="f", typestore=store)
        back = getattr(store, deser)(getattr(store, ser)(msg, "sensor_msgs/msg/PointCloud2"),
                                     "sensor_msgs/msg/PointCloud2")
        a, b = decode_pointcloud2(msg), decode_pointcloud2(back)
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.colors, b.colors)
        np.testing.assert_array_equal(a.pixels, b.pixels)
        assert b.stamp == 5.5 and b.frame_id == "f"


def test_pack_unpack_rgb_exact_on_8bit_values():
    rgb8 = np.array([[0, 0, 0], [255, 255, 255], [255, 0, 128], [1, 2, 3]])
    packed = pack_rgb(rgb8 / 255.0)
    assert packed.tolist() == [0, 0xFFFFFF, 0xFF0080, 0x010203]
    np.testing.assert_allclose(unpack_rgb(packed) * 255, rgb8)


def test_stamp_split_is_exact():
    assert stamp_to_sec_nanosec(12.5) == (12, 500_000_000)
    assert stamp_to_sec_nanosec(0.9999999999) == (1, 0)
    with pytest.raises(PointCloud2Error):
        stamp_to_sec_nanosec(float("nan"))


# ------------------------------------------------------------------ layouts
def test_float64_fields_at_odd_offsets_with_point_and_row_padding():
    rng = np.random.default_rng(4)
    values = xyz_values(rng, 12)
    fields = [("z", 3, 8), ("x", 11, 8), ("y", 21, 8)]  # unaligned, out of order
    msg = make_msg(fields, values, height=3, point_step=37, row_pad=5)
    out = decode_pointcloud2(msg)
    expected = np.array([[v["x"], v["y"], v["z"]] for v in values])
    np.testing.assert_array_equal(out.points, expected)  # FLOAT64: exact
    np.testing.assert_array_equal(out.pixels, np.arange(12))
    assert out.image_shape == (3, 4)
    assert out.stamp == 12.5


@pytest.mark.parametrize("big", [False, True])
def test_endianness_float32_and_float64(big):
    rng = np.random.default_rng(5)
    values = xyz_values(rng, 7)
    for name in ("x", "z"):
        values[2][name] = float("nan")
    fields = [("x", 0, 7), ("y", 4, 7), ("z", 8, 8), ("intensity", 16, 4)]
    for i, v in enumerate(values):
        v["intensity"] = 1000 + i
    msg = make_msg(fields, values, point_step=24, big=big)
    out = decode_pointcloud2(msg)
    keep = [i for i in range(7) if i != 2]
    expected = np.array([[values[i]["x"], values[i]["y"], values[i]["z"]] for i in keep])
    np.testing.assert_allclose(out.points, expected, rtol=1e-6)
    np.testing.assert_array_equal(out.points[:, 2], expected[:, 2])  # the FLOAT64 axis is exact
    np.testing.assert_array_equal(out.intensity, [1000.0 + i for i in keep])
    assert out.pixels is None  # unorganized


@pytest.mark.parametrize("name,datatype", [("rgb", 7), ("rgb", 6), ("rgba", 6)])
def test_packed_colour_fields(name, datatype):
    rgb8 = np.array([[255, 0, 0], [0, 128, 255], [10, 20, 30]], dtype=np.uint32)
    packed = (rgb8[:, 0] << 16) | (rgb8[:, 1] << 8) | rgb8[:, 2]
    if name == "rgba":
        packed = packed | np.uint32(0x7F000000)
    values = xyz_values(np.random.default_rng(6), 3)
    for v, p in zip(values, packed):
        # a FLOAT32 rgb field carries the same 4 bytes reinterpreted as a float
        v[name] = struct.unpack("<f", struct.pack("<I", int(p)))[0] if datatype == 7 else int(p)
    for big in (False, True):
        msg = make_msg([("x", 0, 7), ("y", 4, 7), ("z", 8, 7), (name, 16, datatype)], values,
                       point_step=20, big=big)
        out = decode_pointcloud2(msg)
        np.testing.assert_allclose(out.colors * 255, rgb8)


def test_separate_uint8_rgb_fields():
    values = xyz_values(np.random.default_rng(7), 2)
    values[0].update(r=255, g=0, b=51)
    values[1].update(r=0, g=102, b=255)
    fields = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("r", 12, 2), ("g", 13, 2), ("b", 14, 2)]
    out = decode_pointcloud2(make_msg(fields, values, point_step=16))
    np.testing.assert_allclose(out.colors * 255, [[255, 0, 51], [0, 102, 255]])


def test_non_finite_points_dropped_colors_stay_aligned():
    values = xyz_values(np.random.default_rng(8), 5)
    values[1]["y"] = float("inf")
    values[3]["x"] = float("-inf")
    for i, v in enumerate(values):
        v["rgb"] = i * 10
    out = decode_pointcloud2(make_msg([("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("rgb", 12, 6)], values,
                                      point_step=16))
    assert len(out) == 3
    np.testing.assert_allclose(out.colors[:, 2] * 255, [0, 20, 40])


def test_empty_and_all_nan_clouds_decode_to_zero_points():
    msg = encode_pointcloud2(np.empty((0, 3)), stamp=1.0, frame_id="c")
    assert len(decode_pointcloud2(msg)) == 0
    out = decode_pointcloud2(encode_pointcloud2(np.full((2, 3, 3), np.nan), stamp=1.0, frame_id="c"))
    assert out.points.shape == (0, 3) and out.pixels.shape == (0,) and out.image_shape == (2, 3)


def test_data_as_numpy_array_and_list():
    msg = make_msg([("x", 0, 7), ("y", 4, 7), ("z", 8, 7)], xyz_values(np.random.default_rng(9), 4), point_step=12)
    ref = decode_pointcloud2(msg).points
    msg.data = np.frombuffer(msg.data, dtype=np.uint8)
    np.testing.assert_array_equal(decode_pointcloud2(msg).points, ref)
    msg.data = list(bytes(msg.data))
    np.testing.assert_array_equal(decode_pointcloud2(msg).points, ref)


# ------------------------------------------------------------------ malformed
def _good():
    return make_msg([("x", 0, 7), ("y", 4, 7), ("z", 8, 7)], xyz_values(np.random.default_rng(10), 6),
                    height=2, point_step=12)


def test_truncated_data_raises():
    msg = _good()
    msg.data = msg.data[:-3]
    with pytest.raises(PointCloud2Error, match="69 bytes but height \\* row_step"):
        decode_pointcloud2(msg)


def test_width_height_point_step_mismatch_raises():
    msg = _good()
    msg.width = 4  # 4 * 12 > row_step 36
    with pytest.raises(PointCloud2Error, match="row_step 36 is smaller than width"):
        decode_pointcloud2(msg)
    msg = _good()
    msg.height = 3
    with pytest.raises(PointCloud2Error, match="height \\* row_step"):
        decode_pointcloud2(msg)


def test_missing_xyz_raises_and_lists_fields():
    msg = _good()
    msg.fields = msg.fields[:2]
    with pytest.raises(PointCloud2Error, match=r"no z field.*\['x', 'y'\]"):
        decode_pointcloud2(msg)


def test_unsupported_datatypes_raise():
    msg = _good()
    msg.fields[0].datatype = 3  # INT16 x
    with pytest.raises(PointCloud2Error, match="'x' has datatype INT16"):
        decode_pointcloud2(msg)
    msg = _good()
    msg.fields.append(SimpleNamespace(name="weird", offset=0, datatype=9, count=1))
    with pytest.raises(PointCloud2Error, match="'weird' has unsupported datatype 9"):
        decode_pointcloud2(msg)


def test_field_outside_point_raises():
    msg = _good()
    msg.fields[2].offset = 10  # 10 + 4 > point_step 12
    with pytest.raises(PointCloud2Error, match="does not fit in point_step 12"):
        decode_pointcloud2(msg)


def test_pointcloud2_error_is_a_dataset_error():
    assert issubclass(PointCloud2Error, DatasetError)


def test_encode_rejects_bad_shapes():
    with pytest.raises(PointCloud2Error, match="shape"):
        encode_pointcloud2(np.zeros((4, 2)), stamp=0.0, frame_id="c")
    with pytest.raises(PointCloud2Error, match="colors shape"):
        encode_pointcloud2(np.zeros((4, 3)), np.zeros((3, 3)), stamp=0.0, frame_id="c")
