"""PointCloud2 decode time: voxslam's vectorized decoder vs a per-point ``struct.unpack`` loop.

The thesis's reader decoded each PointCloud2 point by point with ``struct.unpack``; this
script times that approach (``struct_decode`` below: one precompiled ``Struct.unpack_from``
per point, the fastest per-point form; ``struct_decode_per_field``: one ``struct.unpack``
per field, the naive form) against
:func:`voxslam.data.pointcloud2.decode_pointcloud2` on the same organized 640x480 cloud (x, y, z
FLOAT32 + packed rgb, ~10 % invalid NaN pixels), in one process, interleaved, several
repetitions, after checking both return the same points and colours.

Usage::

    python benchmarks/pointcloud2_decode.py [--reps 5] [--width 640] [--height 480]
"""

from __future__ import annotations

import argparse
import math
import statistics
import struct
import time

import numpy as np

from voxslam.data.pointcloud2 import decode_pointcloud2, encode_pointcloud2

_STRUCT_TYPES = {1: "b", 2: "B", 3: "h", 4: "H", 5: "i", 6: "I", 7: "f", 8: "d"}


def struct_decode(msg):
    """Reference decoder in the thesis's style: one ``struct.unpack_from`` per point.

    The per-point format packs x, y, z (and the rgb word) with pad bytes for the gaps, the
    cheapest form of this approach (one call per point rather than one per field).
    Returns (N, 3) float64 finite points and (N, 3) colours in [0, 1] (or None).
    """
    fields = {f.name: f for f in msg.fields}
    names = ["x", "y", "z"] + (["rgb"] if "rgb" in fields else [])
    layout = sorted((fields[n].offset, n, "I" if n == "rgb" else _STRUCT_TYPES[fields[n].datatype]) for n in names)
    fmt, pos = ">" if msg.is_bigendian else "<", 0
    for offset, _, code in layout:
        fmt += "x" * (offset - pos) + code
        pos = offset + struct.calcsize("<" + code)
    order = [n for _, n, _ in layout]
    ix, iy, iz = order.index("x"), order.index("y"), order.index("z")
    irgb = order.index("rgb") if "rgb" in order else None
    unpack = struct.Struct(fmt).unpack_from
    data = bytes(msg.data)
    points, colors = [], []
    for row in range(msg.height):
        for col in range(msg.width):
            values = unpack(data, row * msg.row_step + col * msg.point_step)
            x, y, z = values[ix], values[iy], values[iz]
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
                continue
            points.append((x, y, z))
            if irgb is not None:
                rgb = values[irgb]
                colors.append((((rgb >> 16) & 0xFF) / 255.0, ((rgb >> 8) & 0xFF) / 255.0, (rgb & 0xFF) / 255.0))
    return np.array(points, dtype=np.float64), (np.array(colors) if colors else None)


def struct_decode_per_field(msg):
    """Naive variant: one ``struct.unpack`` per field of each point (slices the buffer)."""
    fields = {f.name: f for f in msg.fields}
    order = ">" if msg.is_bigendian else "<"
    data = bytes(msg.data)
    ox, oy, oz = fields["x"].offset, fields["y"].offset, fields["z"].offset
    orgb = fields["rgb"].offset if "rgb" in fields else None
    points, colors = [], []
    for row in range(msg.height):
        for col in range(msg.width):
            i = row * msg.row_step + col * msg.point_step
            x = struct.unpack(order + "f", data[i + ox:i + ox + 4])[0]
            y = struct.unpack(order + "f", data[i + oy:i + oy + 4])[0]
            z = struct.unpack(order + "f", data[i + oz:i + oz + 4])[0]
            if math.isnan(x) or math.isnan(y) or math.isnan(z):
                continue
            points.append([x, y, z])
            if orgb is not None:
                rgb = struct.unpack(order + "I", data[i + orgb:i + orgb + 4])[0]
                colors.append([((rgb >> 16) & 0xFF) / 255.0, ((rgb >> 8) & 0xFF) / 255.0, (rgb & 0xFF) / 255.0])
    return np.array(points, dtype=np.float64), (np.array(colors) if colors else None)


def make_cloud(width: int, height: int, seed: int = 0):
    """An organized pinhole cloud of a tilted wall, ~10 % NaN pixels, with colours."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    fx = fy = 525.0 * width / 640
    z = 1.5 + 2.0 * u / width + rng.normal(0, 0.005, size=u.shape)
    pts = np.stack([(u - width / 2) / fx * z, (v - height / 2) / fy * z, z], axis=-1)
    pts[rng.random(z.shape) < 0.1] = np.nan
    cols = rng.random((height, width, 3))
    return encode_pointcloud2(pts, cols, stamp=1.0, frame_id="camera")


def _time(fn, inner: int) -> float:
    start = time.perf_counter()
    for _ in range(inner):
        fn()
    return (time.perf_counter() - start) / inner


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=5, help="interleaved repetitions (default 5)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    args = parser.parse_args(argv)

    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    msg = make_cloud(args.width, args.height)
    raw = store.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2")

    fast = decode_pointcloud2(msg)
    ref_points, ref_colors = struct_decode(msg)
    assert np.array_equal(fast.points, ref_points), "decoders disagree on points"
    assert np.array_equal(fast.colors, ref_colors), "decoders disagree on colours"
    naive_points, naive_colors = struct_decode_per_field(msg)
    assert np.array_equal(fast.points, naive_points) and np.array_equal(fast.colors, naive_colors)

    def voxslam_from_bytes():
        return decode_pointcloud2(store.deserialize_cdr(raw, "sensor_msgs/msg/PointCloud2"))

    times = {"struct.unpack per field (naive)": [],
             "struct.unpack loop (thesis style)": [], "voxslam decode_pointcloud2": [],
             "voxslam deserialize (rosbags) + decode": []}
    for _ in range(args.reps):  # interleaved so machine load hits all sides alike
        times["struct.unpack per field (naive)"].append(_time(lambda: struct_decode_per_field(msg), 1))
        times["struct.unpack loop (thesis style)"].append(_time(lambda: struct_decode(msg), 1))
        times["voxslam decode_pointcloud2"].append(_time(lambda: decode_pointcloud2(msg), 10))
        times["voxslam deserialize (rosbags) + decode"].append(_time(voxslam_from_bytes, 10))

    loop_med = statistics.median(times["struct.unpack loop (thesis style)"])
    naive_med = statistics.median(times["struct.unpack per field (naive)"])
    n_pix = args.width * args.height
    print(f"PointCloud2 decode, {args.width}x{args.height} organized cloud (xyz float32 + rgb, "
          f"{len(fast)} of {n_pix} points finite), {args.reps} interleaved repetitions")
    print("speed-up = median time of the reference / median time of the row; 'Struct loop' = one "
          "precompiled Struct.unpack_from per point (fastest per-point form), 'per field' = one "
          "struct.unpack per field")
    print(f"{'decoder':<42} {'median ms':>10} {'min ms':>9} {'max ms':>9} {'vs Struct loop':>15} {'vs per field':>13}")
    for name, values in times.items():
        med = statistics.median(values)
        print(f"{name:<42} {med * 1e3:>10.2f} {min(values) * 1e3:>9.2f} {max(values) * 1e3:>9.2f} "
              f"{loop_med / med:>14.1f}x {naive_med / med:>12.1f}x")


if __name__ == "__main__":
    main()
