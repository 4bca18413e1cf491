"""Write real robot logs (ROS1 bag, ROS2 bag in sqlite3 or mcap, plain MCAP) through ``rosbags``/``mcap``.

Used to record simulated episodes and to build test and benchmark archives; nothing is serialised by
hand: messages are built and serialised with a ``rosbags`` typestore.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from forgevla_cli.errors import UsageError

STORAGES = ("ros1", "ros2-sqlite3", "ros2-mcap", "mcap-ros2", "mcap-ros1")
"""``mcap-ros2`` is a bare ROS2-profile ``.mcap`` file (no bag folder); ``mcap-ros1`` a ROS1-profile one."""


_TYPESTORES: dict[bool, Any] = {}


def _typestore(ros1: bool) -> Any:
    """One typestore per ROS version and process: rosbags compiles serialisers per typestore."""
    from rosbags.typesys import Stores, get_typestore

    if ros1 not in _TYPESTORES:
        _TYPESTORES[ros1] = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    return _TYPESTORES[ros1]


class LogWriter:
    """Open with :func:`open_log_writer`; build messages with :meth:`message`, write with :meth:`write`."""

    def __init__(self, path: Path, storage: str) -> None:
        if storage not in STORAGES:
            raise UsageError(f"unknown log format {storage!r} (choose from {', '.join(STORAGES)})")
        if path.exists():
            raise UsageError(f"{path}: exists; refusing to overwrite")
        self.path = path
        self.storage = storage
        self.ros1 = storage in ("ros1", "mcap-ros1")
        self.typestore = _typestore(self.ros1)
        self._topics: dict[str, Any] = {}
        self._seq: dict[str, int] = {}
        self._writer: Any = None
        self._file: Any = None

    def __enter__(self) -> LogWriter:
        if self.storage == "ros1":
            from rosbags.rosbag1 import Writer as Ros1Writer

            self._writer = Ros1Writer(self.path)
            self._writer.open()
        elif self.storage in ("ros2-sqlite3", "ros2-mcap"):
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Ros2Writer

            plugin = StoragePlugin.MCAP if self.storage == "ros2-mcap" else StoragePlugin.SQLITE3
            self._writer = Ros2Writer(self.path, version=9, storage_plugin=plugin)
            self._writer.open()
        else:
            from mcap.writer import Writer as McapWriter

            self._file = self.path.open("wb")
            self._writer = McapWriter(self._file)
            self._writer.start(profile="ros1" if self.ros1 else "ros2", library="forgevla")
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._file is not None:
            self._writer.finish()
            self._file.close()
        else:
            self._writer.close()

    def header(self, stamp_ns: int, frame_id: str = "", topic: str = "") -> Any:
        """A ``std_msgs/Header`` (ROS1 headers carry a per-topic ``seq``)."""
        types = self.typestore.types
        stamp = types["builtin_interfaces/msg/Time"](
            sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)
        )
        if self.ros1:
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            return types["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame_id)
        return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def message(self, msgtype: str, **fields: Any) -> Any:
        """Build a message of ``msgtype`` (e.g. ``sensor_msgs/msg/JointState``)."""
        return self.typestore.types[msgtype](**fields)

    def add_topic(self, topic: str, msgtype: str) -> None:
        if topic in self._topics:
            return
        if self.storage in ("ros1", "ros2-sqlite3", "ros2-mcap"):
            self._topics[topic] = (self._writer.add_connection(topic, msgtype, typestore=self.typestore), msgtype)
            return
        msgdef, _ = self.typestore.generate_msgdef(msgtype, ros_version=1 if self.ros1 else 2)
        name = msgtype.replace("/msg/", "/") if self.ros1 else msgtype
        schema = self._writer.register_schema(name, "ros1msg" if self.ros1 else "ros2msg", msgdef.encode())
        channel = self._writer.register_channel(topic, "ros1" if self.ros1 else "cdr", schema)
        self._topics[topic] = (channel, msgtype)

    def write(self, topic: str, log_ns: int, msg: Any) -> None:
        """Write ``msg`` on ``topic`` at log time ``log_ns`` (the topic is added on first use)."""
        msgtype = msg.__msgtype__
        self.add_topic(topic, msgtype)
        handle, _ = self._topics[topic]
        if self.ros1:
            data = self.typestore.serialize_ros1(msg, msgtype)
        else:
            data = self.typestore.serialize_cdr(msg, msgtype)
        if self._file is not None:
            self._writer.add_message(handle, log_time=int(log_ns), data=bytes(data), publish_time=int(log_ns))
        else:
            self._writer.write(handle, int(log_ns), data)

    # convenience builders for the message types forgevla reads -----------------------------

    def compressed_image(self, stamp_ns: int, data: bytes, fmt: str = "jpeg", frame_id: str = "camera") -> Any:
        return self.message(
            "sensor_msgs/msg/CompressedImage",
            header=self.header(stamp_ns, frame_id, frame_id),
            format=fmt,
            data=np.frombuffer(data, dtype=np.uint8),
        )

    def raw_image(self, stamp_ns: int, pixels: np.ndarray, encoding: str, frame_id: str = "camera") -> Any:
        height, width = pixels.shape[:2]
        channels = 1 if pixels.ndim == 2 else pixels.shape[2]
        return self.message(
            "sensor_msgs/msg/Image",
            header=self.header(stamp_ns, frame_id, frame_id),
            height=height,
            width=width,
            encoding=encoding,
            is_bigendian=0,
            step=width * channels,
            data=np.ascontiguousarray(pixels, dtype=np.uint8).ravel(),
        )

    def joint_state(
        self, stamp_ns: int, position: Any, velocity: Any = (), effort: Any = (), names: list[str] | None = None
    ) -> Any:
        position = np.asarray(position, dtype=np.float64)
        return self.message(
            "sensor_msgs/msg/JointState",
            header=self.header(stamp_ns, "", "joints"),
            name=names or [f"joint{i}" for i in range(position.size)],
            position=position,
            velocity=np.asarray(velocity, dtype=np.float64),
            effort=np.asarray(effort, dtype=np.float64),
        )

    def float_array(self, values: Any, double: bool = False) -> Any:
        kind = "Float64" if double else "Float32"
        layout = self.message("std_msgs/msg/MultiArrayLayout", dim=[], data_offset=0)
        dtype = np.float64 if double else np.float32
        return self.message(f"std_msgs/msg/{kind}MultiArray", layout=layout, data=np.asarray(values, dtype=dtype))

    def pose_stamped(self, stamp_ns: int, position: Any, orientation: Any, frame_id: str = "base") -> Any:
        pos = self.message("geometry_msgs/msg/Point", x=float(position[0]), y=float(position[1]), z=float(position[2]))
        ori = self.message(
            "geometry_msgs/msg/Quaternion",
            x=float(orientation[0]),
            y=float(orientation[1]),
            z=float(orientation[2]),
            w=float(orientation[3]),
        )
        pose = self.message("geometry_msgs/msg/Pose", position=pos, orientation=ori)
        return self.message("geometry_msgs/msg/PoseStamped", header=self.header(stamp_ns, frame_id, "pose"), pose=pose)

    def twist(self, linear: Any, angular: Any) -> Any:
        v = self.typestore.types["geometry_msgs/msg/Vector3"]
        return self.message(
            "geometry_msgs/msg/Twist",
            linear=v(x=float(linear[0]), y=float(linear[1]), z=float(linear[2])),
            angular=v(x=float(angular[0]), y=float(angular[1]), z=float(angular[2])),
        )


def open_log_writer(path: Path, storage: str) -> LogWriter:
    """A writer for ``storage`` at ``path`` (a ``.bag``, a bag folder, or a ``.mcap`` file)."""
    return LogWriter(path, storage)
