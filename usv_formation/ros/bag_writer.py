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

What it writes is what rosbag2 (Jazzy, bag format version 9) itself writes, field by field
(``rosbag2_storage/yaml.hpp``, ``qos.cpp``, ``rosbag2_storage_mcap/mcap_storage.cpp`` and
``rosbag2_cpp/writers/sequential_writer.cpp`` on rosbag2's jazzy branch):

- ``metadata.yaml``: ``rosbag2_bagfile_information`` with rosbag2's keys in rosbag2's order:
  ``version`` 9, ``storage_identifier`` mcap, ``duration`` / ``starting_time`` in ns (first
  to last message; ``starting_time`` 2^63 - 1 in a bag without messages, as rosbag2 leaves it),
  ``message_count``, ``topics_with_message_count`` (``offered_qos_profiles`` as a YAML
  sequence of maps with the policies by name, as version 9 has it; ``type_description_hash``
  the RIHS01 hash), ``compression_format`` and ``compression_mode`` empty (MCAP chunks are not
  compressed), ``relative_file_paths``, ``files``, ``custom_data`` and ``ros_distro`` jazzy
  (rosbag2 takes it from ``ROS_DISTRO``; the message definitions here are Jazzy's);
- the MCAP file: the same metadata, serialized, in its ``rosbag2`` metadata record, and per
  channel ``offered_qos_profiles`` (a YAML string, as rosbag2 keeps it there) and
  ``topic_type_hash``, so that tools that read the MCAP file alone (``ros2 bag reindex``,
  the mcap storage plugin without ``metadata.yaml``) see the same;
- the offered QoS are those ``ros2 bag record`` finds for a Fast DDS publisher on Jazzy:
  reliability and durability as published, history ``unknown`` with depth 0 (DDS does not
  announce a writer's history), deadline, lifespan and liveliness lease infinite.

Time: every message is logged at the sim time at which it was published or received, which
is what ``ros2 bag record --use-sim-time`` logs (the receive time on ``/clock``). The bag
therefore starts at its first message, the sim's first stamp: sim time is the sim's own clock
and starts where the sim starts it (0 at step 0 of the first episode today), so ``ros2 bag
info`` shows a start in 1970 and ``ros2 bag play --clock`` republishes the recorded times.
Replaying at the recorded pace needs no wall-clock epoch; tools that need one offset at play
time. Bags written before this (``ros_distro: rosbags``, QoS with depth and zero durations)
read the same with :mod:`usv_formation.ros.bag_reader` and ``replay_node``.
"""

from __future__ import annotations

import atexit
import io
import os
import time
import weakref
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

BAG_VERSION = 9
ROS_DISTRO = "jazzy"
# rmw's RMW_DURATION_INFINITE, as rosbag2 writes an infinite QoS duration
INFINITE = {"sec": 9223372036, "nsec": 854775807}
NO_MESSAGE_START_NS = 2**63 - 1  # rosbag2's starting_time of a bag without messages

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
    """A sim publisher's offered QoS as ``ros2 bag record`` finds it over Fast DDS on Jazzy."""
    inf = QosTime(INFINITE["sec"], INFINITE["nsec"])
    return Qos(QosHistory.UNKNOWN, 0, QosReliability.RELIABLE,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               inf, inf, QosLiveliness.AUTOMATIC, inf, False)


def qos_dict(q: Qos) -> dict:
    """One offered QoS profile as rosbag2 (version 9) serializes it: keys in its order, policies
    by name (``rmw_qos_*_policy_to_str``), durations as ``{sec, nsec}``."""
    return {
        "history": q.history.name.lower(), "depth": int(q.depth), "reliability": q.reliability.name.lower(),
        "durability": q.durability.name.lower(),
        "deadline": {"sec": int(q.deadline.sec), "nsec": int(q.deadline.nsec)},
        "lifespan": {"sec": int(q.lifespan.sec), "nsec": int(q.lifespan.nsec)},
        "liveliness": q.liveliness.name.lower(),
        "liveliness_lease_duration": {"sec": int(q.liveliness_lease_duration.sec),
                                      "nsec": int(q.liveliness_lease_duration.nsec)},
        "avoid_ros_namespace_conventions": bool(q.avoid_ros_namespace_conventions),
    }


def dump_yaml(data) -> str:
    """Block-style YAML with the keys in the given order and no line folding (a RIHS01 hash stays
    on its line), as yaml-cpp emits rosbag2's metadata."""
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False, width=1 << 30, allow_unicode=True)


def bag_metadata(*, files: list[dict], topics: list[dict], custom_data: Mapping[str, str] | None = None) -> dict:
    """rosbag2's ``BagMetadata`` (version 9, MCAP) as ``YAML::convert<BagMetadata>::encode`` lays it
    out. ``files``: ``{path, first_ns, last_ns, message_count}`` per file; ``topics``:
    ``{name, type, qos: [Qos], hash, message_count}`` per topic."""
    counted = [f for f in files if f["message_count"]]
    start = min((f["first_ns"] for f in counted), default=NO_MESSAGE_START_NS)
    end = max((f["last_ns"] for f in counted), default=start)

    def span(first, last, n):
        return ({"nanoseconds_since_epoch": int(first if n else NO_MESSAGE_START_NS)},
                {"nanoseconds": int(last - first if n else 0)})

    bag_start, bag_duration = span(start, end, len(counted))
    file_entries = []
    for f in files:
        f_start, f_duration = span(f["first_ns"], f["last_ns"], f["message_count"])
        file_entries.append({"path": f["path"], "starting_time": f_start, "duration": f_duration,
                             "message_count": int(f["message_count"])})
    return {
        "version": BAG_VERSION,
        "storage_identifier": "mcap",
        "duration": bag_duration,
        "starting_time": bag_start,
        "message_count": int(sum(f["message_count"] for f in files)),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t["name"], "type": t["type"], "serialization_format": "cdr",
                                "offered_qos_profiles": [qos_dict(q) for q in t["qos"]],
                                "type_description_hash": t["hash"]},
             "message_count": int(t["message_count"])}
            for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f["path"] for f in files],
        "files": file_entries,
        "custom_data": dict(custom_data) if custom_data else None,  # yaml-cpp writes an empty map as ~
        "ros_distro": ROS_DISTRO,
    }


def _close_at_exit(ref) -> None:
    rec = ref()
    if rec is not None:
        rec.close()


class BagRecorder:
    """Write messages of the given topics to a new rosbag2 bag at ``path`` (MCAP, version 9).

    ``topics`` maps each fully-qualified topic name to its message type (class or
    ``'pkg/msg/Name'``). Topics in ``latched`` are recorded as offered with transient-local
    durability, so that ``ros2 bag play`` republishes them latched. ``param_name`` is the
    parameter named in the error when ``path`` exists already. ``custom_data`` (str -> str) goes
    into the metadata's ``custom_data``, as ``ros2 bag record --custom-data`` puts it there.
    """

    def __init__(self, path, topics: Mapping[str, Any], *, latched: Iterable[str] = (),
                 flush_interval_s: float = 1.0, param_name: str = "record",
                 custom_data: Mapping[str, str] | None = None):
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
        if custom_data is not None and not all(isinstance(k, str) and isinstance(v, str)
                                               for k, v in dict(custom_data).items()):
            raise ValueError(f"custom_data must map strings to strings, got {custom_data!r}")
        self.custom_data = dict(custom_data or {})
        self.flush_interval_s = float(flush_interval_s)
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._rosbag2_channels(self._writer.storage)
        self._conns = {}
        self._qos = {}
        try:
            for name, tname in types.items():
                self._qos[name] = [_qos(name in latched)]
                self._conns[name] = self._writer.add_connection(
                    name, tname, typestore=ts, offered_qos_profiles=self._qos[name])
        except Exception:
            self._writer.close()
            raise
        self.topics = dict(types)
        self.counts = {name: 0 for name in types}
        self.first_ns: int | None = None
        self.last_ns: int | None = None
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
        t_ns = int(t_ns)
        self._writer.write(conn, t_ns, data)
        self.counts[topic] += 1
        if self.first_ns is None or t_ns < self.first_ns:
            self.first_ns = t_ns
        if self.last_ns is None or t_ns > self.last_ns:
            self.last_ns = t_ns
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
        meta = self.metadata()
        storage = self._writer.storage
        close_storage = storage.close
        # the MCAP file's own "rosbag2" metadata record: rosbag2's serialization, not rosbags'
        storage.close = lambda version, _text: close_storage(version, dump_yaml(meta).strip())
        self._writer.close()  # finalises the MCAP file and writes rosbags' metadata.yaml ...
        tmp = self.path / "metadata.yaml.tmp"  # ... which rosbag2's layout replaces, atomically
        tmp.write_text(dump_yaml({"rosbag2_bagfile_information": meta}))
        os.replace(tmp, self.path / "metadata.yaml")

    def metadata(self) -> dict:
        """The bag's ``rosbag2_bagfile_information`` as rosbag2 writes it (:func:`bag_metadata`)."""
        n = sum(self.counts.values())
        name = self._writer.storage.path.name if self._writer.storage is not None else self.path.name + ".mcap"
        files = [{"path": name, "first_ns": self.first_ns or 0, "last_ns": self.last_ns or 0, "message_count": n}]
        topics = [{"name": t, "type": self.topics[t], "qos": self._qos[t], "hash": self._conns[t].digest,
                   "message_count": self.counts[t]} for t in self.topics]
        return bag_metadata(files=files, topics=topics, custom_data=self.custom_data)

    @staticmethod
    def _rosbag2_channels(storage) -> None:
        """Channels as rosbag2's MCAP plugin writes them: metadata ``offered_qos_profiles`` (YAML
        text, rosbag2's key order) and ``topic_type_hash`` (rosbags writes only the first). Built
        on rosbags' own MCAP record writers; with a rosbags whose internals differ, its channels
        stay as they are."""
        from rosbags.rosbag2 import storage_mcap as sm  # noqa: PLC0415

        needed = ("channels", "channel_stats", "chunk", "schemas")
        if not (all(hasattr(storage, a) for a in needed) and hasattr(sm, "Channel") and hasattr(sm, "write_channel")
                and hasattr(sm, "write_string")):
            return  # pragma: no cover - another rosbags version

        def add_connection(connection, _offered_qos_profiles: str) -> None:
            qos = connection.ext.offered_qos_profiles
            meta = io.BytesIO()
            sm.write_string(meta, "offered_qos_profiles")
            sm.write_string(meta, dump_yaml([qos_dict(q) for q in qos]).strip() if qos else "")
            sm.write_string(meta, "topic_type_hash")
            sm.write_string(meta, connection.digest)
            storage.channels.append(sm.Channel(connection.id, connection.msgtype, connection.topic,
                                               connection.ext.serialization_format, meta.getvalue()))
            storage.channel_stats[connection.id] = 0
            sm.write_channel(storage.chunk.bio, storage.channels[-1], storage.schemas)

        storage.add_connection = add_connection

    def __enter__(self) -> "BagRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover - best effort only
        try:
            self.close()
        except Exception:
            pass


__all__ = ["BagRecorder", "BagExistsError", "BAG_VERSION", "ROS_DISTRO", "msgtype_name", "jazzy_typestore",
           "bag_metadata", "qos_dict", "dump_yaml"]
