"""Recording rosbag2 bags (MCAP storage, bag format version 9) without rosbag2.

:class:`BagRecorder` writes with the ``rosbags`` writer (MCAP storage plugin), message
definitions and type hashes from rosbags' ROS 2 Jazzy typestore (identical to the
``RIHS01`` hashes rclpy reports), and CDR payloads from ``rclpy.serialization``. The result
is a normal rosbag2 directory (``<name>/<name>.mcap`` + ``metadata.yaml``) for
``ros2 bag play``/``info``, Foxglove, ``rosbags`` and the ``mcap`` readers.

Durability of what was written:

- :meth:`BagRecorder.close` finalises the MCAP file (summary, footer) and writes
  ``metadata.yaml``; it is idempotent, runs from ``with`` blocks and, as a last resort, at
  interpreter exit. Nodes close their recorder when they shut down, which on SIGINT/SIGTERM
  is what rclpy's signal handlers make them do: a bag of an interrupted run is complete.
- Messages are buffered in an MCAP chunk in memory; the chunk is written and the file flushed
  every ``flush_interval_s`` seconds of wall time (and at 1 MiB). A process killed without a
  chance to close (SIGKILL, power loss) leaves every flushed chunk on disk, but no footer and
  no ``metadata.yaml``: recover it with ``mcap recover`` and ``ros2 bag reindex``.
"""

from __future__ import annotations

import atexit
import time
import weakref
from pathlib import Path
from typing import Any, Iterable, Mapping

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

BAG_VERSION = 9

_typestore = None


def jazzy_typestore():
    """rosbags' typestore of the ROS 2 Jazzy message definitions (built once)."""
    global _typestore
    if _typestore is None:
        _typestore = get_typestore(Stores.ROS2_JAZZY)
    return _typestore


class BagExistsError(FileExistsError):
    """The output directory of a recording exists already (a recording never overwrites)."""


def msgtype_name(msg_type: Any) -> str:
    """``'pkg/msg/Name'`` for a generated message class or a type string
    (``'pkg/msg/Name'`` or ``'pkg/Name'``)."""
    if isinstance(msg_type, str):
        parts = msg_type.strip("/").split("/")
        if len(parts) == 2:
            parts = [parts[0], "msg", parts[1]]
        if len(parts) != 3 or not all(parts):
            raise ValueError(f"message type {msg_type!r} is not of the form 'pkg/msg/Name'")
        return "/".join(parts)
    if isinstance(msg_type, type):
        mod = msg_type.__module__.split(".")
        if len(mod) >= 2 and mod[1] in ("msg", "srv", "action"):
            return f"{mod[0]}/{mod[1]}/{msg_type.__name__}"
    raise TypeError(f"cannot tell the ROS message type of {msg_type!r}; pass a message class or 'pkg/msg/Name'")


def _qos(transient_local: bool) -> Qos:
    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, 1 if transient_local else 10, QosReliability.RELIABLE,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               zero, zero, QosLiveliness.AUTOMATIC, zero, False)


def _close_at_exit(ref) -> None:
    rec = ref()
    if rec is not None:
        rec.close()


class BagRecorder:
    """Write messages of the given topics to a new rosbag2 bag at ``path`` (MCAP, version 9).

    ``topics`` maps each fully-qualified topic name to its message type (class or
    ``'pkg/msg/Name'``). Topics in ``latched`` are recorded as offered with transient-local
    durability, so that ``ros2 bag play`` republishes them latched. ``param_name`` is the
    parameter named in the error when ``path`` exists already.
    """

    def __init__(self, path, topics: Mapping[str, Any], *, latched: Iterable[str] = (),
                 flush_interval_s: float = 1.0, param_name: str = "record"):
        from rclpy.serialization import serialize_message  # noqa: PLC0415 - rclpy only when recording

        self._serialize = serialize_message
        self.path = Path(path)
        if self.path.exists():
            raise BagExistsError(
                f"bag output directory '{self.path}' exists already; the recorder never overwrites: "
                f"give the '{param_name}' parameter a new directory (or remove the old bag)")
        if not self.path.parent.is_dir():
            raise FileNotFoundError(
                f"cannot record to '{self.path}': parent directory '{self.path.parent}' does not exist "
                f"(parameter '{param_name}')")
        if not topics:
            raise ValueError("a recording needs at least one topic")
        latched = set(latched)
        unknown = latched - set(topics)
        if unknown:
            raise ValueError(f"latched topics {sorted(unknown)} are not among the recorded topics")
        ts = jazzy_typestore()
        types = {}
        for name, t in topics.items():
            if not isinstance(name, str) or not name.startswith("/"):
                raise ValueError(f"topic names must be fully qualified ('/...'), got {name!r}")
            tname = msgtype_name(t)
            if tname not in ts.fielddefs:
                raise ValueError(f"message type {tname!r} of topic {name!r} is not a ROS 2 Jazzy type known to rosbags")
            types[name] = tname
        self.flush_interval_s = float(flush_interval_s)
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._conns = {}
        try:
            for name, tname in types.items():
                self._conns[name] = self._writer.add_connection(
                    name, tname, typestore=ts, offered_qos_profiles=[_qos(name in latched)])
        except Exception:
            self._writer.close()
            raise
        self.topics = dict(types)
        self.counts = {name: 0 for name in types}
        self._next_flush = time.monotonic() + self.flush_interval_s
        self._closed = False
        atexit.register(_close_at_exit, weakref.ref(self))

    # ------------------------------------------------------------------ writing
    @property
    def closed(self) -> bool:
        return self._closed

    def write(self, topic: str, msg: Any, t_ns: int) -> None:
        """Record ``msg`` (a message object, or its CDR bytes) on ``topic`` at ``t_ns`` (receive time, ns)."""
        if self._closed:
            raise RuntimeError(f"bag '{self.path}' is closed; cannot write to {topic!r}")
        conn = self._conns.get(topic)
        if conn is None:
            raise KeyError(f"topic {topic!r} is not recorded in '{self.path}'; recorded: {sorted(self._conns)}")
        data = msg if isinstance(msg, (bytes, bytearray, memoryview)) else self._serialize(msg)
        self._writer.write(conn, int(t_ns), data)
        self.counts[topic] += 1
        if time.monotonic() >= self._next_flush:
            self.flush()

    def flush(self) -> None:
        """Write the pending MCAP chunk and flush the file to the operating system."""
        if self._closed:
            return
        storage = self._writer.storage
        chunk = getattr(storage, "chunk", None)
        if chunk is not None and chunk.msgs and hasattr(storage, "close_chunk"):  # only chunks with messages
            storage.close_chunk()
        bio = getattr(storage, "bio", None)
        if bio is not None:
            bio.flush()
        self._next_flush = time.monotonic() + self.flush_interval_s

    def close(self) -> None:
        """Finalise the MCAP file and write ``metadata.yaml``. Safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        self._writer.close()

    def __enter__(self) -> "BagRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover - best effort only
        try:
            self.close()
        except Exception:
            pass


__all__ = ["BagRecorder", "BagExistsError", "BAG_VERSION", "msgtype_name", "jazzy_typestore"]
