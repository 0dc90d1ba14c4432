"""A bag recorded by sim_node is what rosbag2 (Jazzy, version 9) writes: metadata.yaml field by
field against a reference built from rosbag2's format (rosbag2_storage/yaml.hpp, qos.cpp,
rosbag2_storage_mcap/mcap_storage.cpp and sequential_writer.cpp, jazzy branch), with counts and
times taken from the MCAP file's own messages; and bags written before keep reading."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from ros_domains import module_domain  # noqa: E402 - test/ is on sys.path under pytest
from usv_formation.ros.bag_reader import open_bag, read_bag, read_bag_mcap

DOMAIN = module_domain(47)  # this module's own ROS_DOMAIN_ID (conftest's fixtures follow it)
STEPS = 12
LATCHED = {"/leader/goal", "/world/markers", "/sim/status", "/sim/episode"}  # sim_node's transient-local publishers
INFINITE = {"sec": 9223372036, "nsec": 854775807}  # rmw's RMW_DURATION_INFINITE


def _rosbag2_qos(durability: str) -> dict:
    """What ``ros2 bag record`` stores for a Fast DDS publisher on Jazzy: the graph reports
    reliability, durability and the durations, not history/depth (``unknown``, 0); version 9
    names the policies (``rmw_qos_*_policy_to_str``)."""
    return {"history": "unknown", "depth": 0, "reliability": "reliable", "durability": durability,
            "deadline": INFINITE, "lifespan": INFINITE, "liveliness": "automatic",
            "liveliness_lease_duration": INFINITE, "avoid_ros_namespace_conventions": False}


def _mcap_facts(mcap_file: Path):
    """Per topic: (type, message count, RIHS01 hash, channel metadata) and the log times, from the MCAP file."""
    from mcap.reader import make_reader

    with open(mcap_file, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        schemas = summary.schemas
        topics = {ch.topic: {"type": schemas[ch.schema_id].name, "count": 0, "meta": dict(ch.metadata)}
                  for ch in summary.channels.values()}
        times = []
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            topics[channel.topic]["count"] += 1
            times.append(message.log_time)
        records = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        header = reader.get_header()
    return topics, times, records, header, summary.statistics


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A real sim-time run: sim_node in realtime mode (no agents needed) for STEPS steps, recording."""
    import os
    import subprocess
    import sys

    tmp = tmp_path_factory.mktemp("bag")
    bag = tmp / "run"
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(tmp / "ros_log"), PYTHONUNBUFFERED="1")
    env.pop("ROS_STATIC_PEERS", None)
    log = tmp / "sim.log"
    with open(log, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "usv_formation.ros.sim_node", "--ros-args",
                                 "-p", "scenario:=triangle_static", "-p", "mode:=realtime", "-p", "rate_hz:=20.0",
                                 "-p", "start_wait_s:=0.0",
                                 "-p", f"max_steps:={STEPS}", "-p", f"record:={bag}"],
                                env=env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            rc = proc.wait(timeout=120)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, 9)
                proc.wait(timeout=5)
    assert rc == 0, log.read_text()
    return bag


def test_metadata_is_what_rosbag2_writes_field_by_field(recorded):
    bag = recorded
    (mcap_file,) = bag.glob("*.mcap")
    topics, times, records, header, stats = _mcap_facts(mcap_file)
    assert len(times) > 0 and header.profile == "ros2"
    text = (bag / "metadata.yaml").read_text()
    doc = yaml.safe_load(text)
    assert list(doc) == ["rosbag2_bagfile_information"]
    meta = doc["rosbag2_bagfile_information"]
    start, end = min(times), max(times)
    name = mcap_file.name
    # YAML::convert<rosbag2_storage::BagMetadata>::encode, in its key order
    reference = {
        "version": 9,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": end - start},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": len(times),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t, "type": f["type"], "serialization_format": "cdr",
                                "offered_qos_profiles": [_rosbag2_qos("transient_local" if t in LATCHED else "volatile")],
                                "type_description_hash": f["meta"]["topic_type_hash"]},
             "message_count": f["count"]}
            for t, f in topics.items()],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [name],
        "files": [{"path": name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": end - start}, "message_count": len(times)}],
        "custom_data": None,
        "ros_distro": "jazzy",
    }
    assert list(meta) == list(reference)
    for key, want in reference.items():
        if key == "topics_with_message_count":
            got = {t["topic_metadata"]["name"]: t for t in meta[key]}
            assert set(got) == set(topics)
            for t in want:
                assert got[t["topic_metadata"]["name"]] == t, t["topic_metadata"]["name"]
        else:
            assert meta[key] == want, key
    # sim time: the bag starts at its first message, the sim's first stamp; steps are 0.5 s apart
    assert start == 0 and end == STEPS * 500_000_000
    assert stats.message_start_time == start and stats.message_end_time == end
    assert stats.message_count == len(times)
    # every RIHS01 hash is the one of the Jazzy definition
    for t, f in topics.items():
        assert f["meta"]["topic_type_hash"].startswith("RIHS01_") and len(f["meta"]["topic_type_hash"]) == 71, t
    # a hash and a QoS line are not folded (yaml-cpp writes each scalar on its key's line)
    assert all(line.strip() != "RIHS01_" and not line.startswith("      RIHS01") for line in text.splitlines())


def test_the_mcap_file_carries_the_same_metadata_and_rosbag2_channel_metadata(recorded):
    (mcap_file,) = recorded.glob("*.mcap")
    topics, times, records, _, _ = _mcap_facts(mcap_file)
    # mcap_storage.cpp update_metadata: record "rosbag2", key serialized_metadata = the encoded BagMetadata
    inner = yaml.safe_load(records["rosbag2"]["serialized_metadata"])
    assert inner == yaml.safe_load((recorded / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    # mcap_storage.cpp create_topic: per channel offered_qos_profiles (YAML text) and topic_type_hash
    for t, f in topics.items():
        assert set(f["meta"]) == {"offered_qos_profiles", "topic_type_hash"}, t
        assert yaml.safe_load(f["meta"]["offered_qos_profiles"]) == [
            _rosbag2_qos("transient_local" if t in LATCHED else "volatile")], t


def test_rosbag2_v9_decoder_rules_accept_the_metadata(recorded):
    """The checks of YAML::convert<BagMetadata>::decode for version 9: each field present, of the
    type it is read as (a string where rosbag2 reads ``as<std::string>``, sequences where it needs
    ``IsSequence``: a version-9 offered_qos_profiles given as a string would be refused)."""
    meta = yaml.safe_load((recorded / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert isinstance(meta["version"], int) and meta["version"] >= 9
    for key in ("storage_identifier", "compression_format", "compression_mode", "ros_distro"):
        assert isinstance(meta[key], str), key
    assert isinstance(meta["duration"]["nanoseconds"], int) and meta["duration"]["nanoseconds"] >= 0
    assert isinstance(meta["starting_time"]["nanoseconds_since_epoch"], int)
    assert isinstance(meta["relative_file_paths"], list) and all(isinstance(p, str) for p in meta["relative_file_paths"])
    assert meta["custom_data"] is None or all(isinstance(v, str) for v in meta["custom_data"].values())
    for f in meta["files"]:
        assert set(f) == {"path", "starting_time", "duration", "message_count"}
    for t in meta["topics_with_message_count"]:
        tm = t["topic_metadata"]
        assert isinstance(tm["offered_qos_profiles"], list)
        for q in tm["offered_qos_profiles"]:
            assert q["history"] in ("system_default", "keep_last", "keep_all", "unknown")
            assert q["reliability"] in ("system_default", "reliable", "best_effort", "unknown", "best_available")
            assert q["durability"] in ("system_default", "transient_local", "volatile", "unknown", "best_available")
            assert q["liveliness"] in ("system_default", "automatic", "manual_by_topic", "unknown", "best_available")
            for d in ("deadline", "lifespan", "liveliness_lease_duration"):
                assert set(q[d]) == {"sec", "nsec"}
        assert isinstance(tm["type_description_hash"], str)
    assert sum(t["message_count"] for t in meta["topics_with_message_count"]) == meta["message_count"]
    assert sum(f["message_count"] for f in meta["files"]) == meta["message_count"]


def test_both_readers_agree_with_the_metadata_counts(recorded):
    meta = yaml.safe_load((recorded / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    a, b = read_bag(recorded), read_bag_mcap(recorded)
    assert {k: len(v) for k, v in a.items()} == counts == {k: len(v) for k, v in b.items()}
    assert len(a["/leader/odom"]) == STEPS + 1


def test_empty_bag_metadata_is_rosbag2s(tmp_path):
    """A bag closed without messages: starting_time stays at rosbag2's initial value (2^63 - 1), duration 0."""
    from usv_formation.ros.bag_writer import BagRecorder

    rec = BagRecorder(tmp_path / "empty", {"/clock": "rosgraph_msgs/msg/Clock"})
    rec.close()
    meta = yaml.safe_load((tmp_path / "empty" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == 0 and meta["duration"] == {"nanoseconds": 0}
    assert meta["starting_time"] == {"nanoseconds_since_epoch": 2**63 - 1}
    assert meta["files"][0]["message_count"] == 0
    assert read_bag(tmp_path / "empty") == {"/clock": []}


def test_custom_data_goes_into_the_metadata_and_is_checked(tmp_path):
    from usv_formation.ros.bag_writer import BagRecorder

    rec = BagRecorder(tmp_path / "c", {"/clock": "rosgraph_msgs/msg/Clock"}, custom_data={"run": "seed 3"})
    rec.close()
    meta = yaml.safe_load((tmp_path / "c" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"] == {"run": "seed 3"}
    with pytest.raises(ValueError, match="custom_data must map strings to strings"):
        BagRecorder(tmp_path / "d", {"/clock": "rosgraph_msgs/msg/Clock"}, custom_data={"n": 3})


def test_bags_in_the_old_layout_still_read(tmp_path):
    """What BagRecorder wrote before (rosbags' own metadata: ros_distro rosbags, QoS with depth and
    zero durations) reads with both readers, and replay_node still tells the latched topics."""
    from rclpy.serialization import serialize_message
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    from usv_formation.ros.bag_reader import open_bag
    from usv_formation.ros.bag_writer import jazzy_typestore
    from usv_formation.ros.replay_node import _latched

    zero = QosTime(0, 0)

    def qos(latched):
        return Qos(QosHistory.KEEP_LAST, 1 if latched else 10, QosReliability.RELIABLE,
                   QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE, zero, zero,
                   QosLiveliness.AUTOMATIC, zero, False)

    path = tmp_path / "old"
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    ts = jazzy_typestore()
    c_clock = w.add_connection("/clock", "rosgraph_msgs/msg/Clock", typestore=ts, offered_qos_profiles=[qos(False)])
    c_status = w.add_connection("/sim/status", "std_msgs/msg/String", typestore=ts, offered_qos_profiles=[qos(True)])
    for k in range(3):
        clock = Clock()
        clock.clock.sec = k
        w.write(c_clock, k * 1_000_000_000, serialize_message(clock))
    w.write(c_status, 0, serialize_message(String(data="{}")))
    w.close()
    assert yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["ros_distro"] == "rosbags"
    a, b = read_bag(path), read_bag_mcap(path)
    assert [m.clock.sec for _, m in a["/clock"]] == [m.clock.sec for _, m in b["/clock"]] == [0, 1, 2]
    with open_bag(path) as reader:
        latched = {c.topic: _latched(c) for c in reader.connections}
    assert latched == {"/clock": False, "/sim/status": True}


def test_replay_node_tells_latched_topics_of_a_new_bag(recorded):
    from usv_formation.ros.bag_reader import open_bag
    from usv_formation.ros.replay_node import _latched

    with open_bag(recorded) as reader:
        latched = {c.topic for c in reader.connections if _latched(c)}
    assert latched == LATCHED


# ------------------------------------------------------------------------------ Foxglove
LAYOUT = Path(__file__).resolve().parents[1] / "foxglove" / "usv_formation_layout.json"


def _layout_panels(node) -> list[str]:
    """Panel ids in a Foxglove layout tree (a panel id, or a split with first/second)."""
    if isinstance(node, str):
        return [node]
    assert set(node) >= {"first", "second", "direction"} and node["direction"] in ("row", "column"), node
    return _layout_panels(node["first"]) + _layout_panels(node["second"])


def _layout_topics(layout: dict) -> dict[str, str]:
    """Every topic a panel names -> the panel: 3D ``topics`` keys, Plot ``paths`` values and
    RawMessages ``topicPath`` (a message path is the topic, then ``.field`` / ``[i]``)."""
    def topic_of(path: str) -> str:
        return re.match(r"(/[^.\[{]*)", path).group(1)

    out = {}
    for pid, cfg in layout["configById"].items():
        kind = pid.split("!")[0]
        if kind == "3D":
            for t in cfg.get("topics", {}):
                out[t] = pid
        elif kind == "Plot":
            for p in cfg["paths"]:
                out[topic_of(p["value"])] = pid
        elif kind == "RawMessages":
            out[topic_of(cfg["topicPath"])] = pid
    return out


def test_foxglove_layout_parses_and_names_only_topics_of_a_recorded_bag(recorded):
    import json

    layout = json.loads(LAYOUT.read_text())
    assert set(layout) >= {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"}
    panels = _layout_panels(layout["layout"])
    assert sorted(panels) == sorted(layout["configById"])  # every panel placed once, none dangling
    assert {p.split("!")[0] for p in panels} >= {"3D", "Plot", "RawMessages"}
    named = _layout_topics(layout)
    assert "/world/markers" in named and "/leader/odom" in named and "/sim/status" in named
    with open_bag(recorded) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
    unknown = {t: pid for t, pid in named.items() if t not in types}
    assert not unknown, f"the layout names topics a recorded bag does not have: {unknown}"
    # the fields a Plot reads exist: a number in the recorded messages (the commands, which this
    # agent-less recording lacks, in an empty message of their type, down to the array)
    from usv_formation.ros.replay_node import message_class

    msgs = read_bag(recorded, sorted({t for t, pid in named.items() if pid.startswith("Plot")}))
    numbers = 0
    for pid, cfg in layout["configById"].items():
        if pid.startswith("Plot"):
            for p in cfg["paths"]:
                topic = re.match(r"(/[^.\[]*)", p["value"]).group(1)
                value = msgs[topic][-1][1] if msgs[topic] else message_class(types[topic])()
                for field, index in re.findall(r"\.(\w+)|\[(\d+)\]", p["value"][len(topic):]):
                    if field:
                        value = getattr(value, field)
                    elif len(value):
                        value = value[int(index)]
                    else:
                        break
                else:
                    assert isinstance(float(value), float), p["value"]
                    numbers += 1
    assert numbers >= 8


def test_setup_installs_the_layout_under_share(monkeypatch):
    """setup.py's data_files put the layout at share/usv_formation/foxglove/ (what colcon installs)."""
    import runpy

    import setuptools

    root = Path(__file__).resolve().parents[1]
    seen = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kw: seen.update(kw))
    monkeypatch.chdir(root)
    runpy.run_path(str(root / "setup.py"), run_name="__main__")
    files = {dest: srcs for dest, srcs in seen["data_files"]}
    assert "foxglove/usv_formation_layout.json" in files["share/usv_formation/foxglove"]
