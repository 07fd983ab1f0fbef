"""Test helpers: write small bags with arbitrary topics/types/stamps (ROS1, sqlite3, mcap).

Independent of :func:`voxslam.data.bag.write_sequence_bag` so reader tests can use
stamps, types and topics that writer never produces (different cloud and pose stamps,
Odometry/PoseStamped, TF trees, several cloud topics).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore

from voxslam.core import se3
from voxslam.data.pointcloud2 import encode_pointcloud2, stamp_to_sec_nanosec


class BagBuilder:
    """Collects ``(topic, msgtype, stamp, message)`` and writes them in one go."""

    def __init__(self, storage: str = "mcap"):
        self.storage = storage
        self.ros1 = storage == "ros1"
        self.store = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.store.types:  # the ROS1 store lacks it
            from rosbags.typesys import get_types_from_msg

            self.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                   "tf2_msgs/msg/TFMessage"))
        self.types = self.store.types
        self.messages: list[tuple[str, str, float, object]] = []
        self.empty: list[tuple[str, str]] = []   # (topic, msgtype) of topics without a message

    def empty_topic(self, topic: str, msgtype: str):
        """A topic the bag lists but holds no message of."""
        self.empty.append((topic, msgtype))

    # ------------------------------------------------------------ message builders
    def header(self, stamp: float, frame_id: str):
        sec, nanosec = stamp_to_sec_nanosec(stamp)
        kwargs = {"stamp": self.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), "frame_id": frame_id}
        if self.ros1:
            kwargs["seq"] = 0
        return self.types["std_msgs/msg/Header"](**kwargs)

    def _pose(self, pose):
        t = self.types
        q = se3.matrix_to_quat(pose[:3, :3])
        return t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(pose[0, 3]), y=float(pose[1, 3]), z=float(pose[2, 3])),
            orientation=t["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        )

    def _transform(self, pose):
        t = self.types
        q = se3.matrix_to_quat(pose[:3, :3])
        return t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=float(pose[0, 3]), y=float(pose[1, 3]), z=float(pose[2, 3])),
            rotation=t["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        )

    def cloud(self, topic: str, stamp: float, points, colors=None, frame_id="cam", log_stamp=None):
        msg = encode_pointcloud2(points, colors, stamp=stamp, frame_id=frame_id, typestore=self.store)
        self.messages.append((topic, "sensor_msgs/msg/PointCloud2", stamp if log_stamp is None else log_stamp, msg))

    def odometry(self, topic: str, stamp: float, pose, frame_id="map"):
        t = self.types
        cov = np.zeros(36)
        msg = t["nav_msgs/msg/Odometry"](
            header=self.header(stamp, frame_id), child_frame_id="base",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=self._pose(pose), covariance=cov),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                                   angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
                covariance=cov),
        )
        self.messages.append((topic, "nav_msgs/msg/Odometry", stamp, msg))

    def pose_stamped(self, topic: str, stamp: float, pose, frame_id="map"):
        msg = self.types["geometry_msgs/msg/PoseStamped"](header=self.header(stamp, frame_id), pose=self._pose(pose))
        self.messages.append((topic, "geometry_msgs/msg/PoseStamped", stamp, msg))

    def tf(self, topic: str, stamp: float, transforms):
        """``transforms``: list of ``(parent, child, 4x4 parent_T_child)``."""
        t = self.types
        items = [t["geometry_msgs/msg/TransformStamped"](header=self.header(stamp, parent), child_frame_id=child,
                                                          transform=self._transform(pose))
                 for parent, child, pose in transforms]
        self.messages.append((topic, "tf2_msgs/msg/TFMessage", stamp, t["tf2_msgs/msg/TFMessage"](transforms=items)))

    def string(self, topic: str, stamp: float, text: str):
        self.messages.append((topic, "std_msgs/msg/String", stamp, self.types["std_msgs/msg/String"](data=text)))

    # ------------------------------------------------------------ writing
    def write(self, path: Path, damage=None) -> Path:
        """Write the bag; ``damage(topic, k, raw) -> raw`` may rewrite the serialized bytes of the
        k-th message of each topic (a corrupt message)."""
        path = Path(path)
        counts: dict[str, int] = {}
        order = sorted(range(len(self.messages)), key=lambda i: self.messages[i][2])
        if self.ros1:
            from rosbags.rosbag1 import Writer

            writer = Writer(path)
            serialize = self.store.serialize_ros1
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
            writer = Writer(path, version=9, storage_plugin=plugin)
            serialize = self.store.serialize_cdr
        conns = {}
        with writer:
            for topic, msgtype in self.empty:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=self.store)
            for i in order:
                topic, msgtype, stamp, msg = self.messages[i]
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=self.store)
                raw = serialize(msg, msgtype)
                if damage is not None:
                    counts[topic] = counts.get(topic, -1) + 1
                    raw = damage(topic, counts[topic], raw)
                writer.write(conns[topic], int(round(stamp * 1e9)), raw)
        return path


def tiny_cloud(seed: int, shape=(3, 4), nan_pixel: int | None = 0):
    """An organized (H, W, 3) cloud in front of the camera, with one NaN pixel, and colours."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, size=shape + (3,))
    pts[..., 2] += 3.0
    if nan_pixel is not None:
        pts.reshape(-1, 3)[nan_pixel] = np.nan
    return pts, rng.random(shape + (3,))


def pose_at(x: float, yaw: float = 0.0) -> np.ndarray:
    return se3.make_pose(se3.rotvec_to_matrix([0.0, 0.0, yaw]), [x, 0.5 * x, 0.1])
