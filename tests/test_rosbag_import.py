"""Importing ROS 2 bags, ROS 1 bags and MCAP files, and every way such a recording can be wrong.

The recordings are written here with rosbags' own writers (and the mcap package's writer for a
plain MCAP file): joint states and wrenches whose values are linear ramps in time, so that the
resampled slots can be checked exactly.
"""

import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("mcap")

from mcap.writer import Writer as McapWriter
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from modeswitch.cli import main
from modeswitch.data import PANDA_CHANNELS, load_dataset
from modeswitch.data.rosbag import (
    BagConfig,
    JointStateSource,
    import_bags,
    load_mapping,
    mapping_from_dict,
)
from modeswitch.errors import DataError, ModeswitchError

ROS2 = get_typestore(Stores.ROS2_HUMBLE)
ROS1 = get_typestore(Stores.ROS1_NOETIC)
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
T0 = 1_700_000_000 * 10**9  # the recordings start at a realistic epoch time, in nanoseconds
MS = 1_000_000
J = np.arange(1, 8)
TYPES = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/wrench": "geometry_msgs/msg/WrenchStamped",
    "/pen_tip": "geometry_msgs/msg/PoseStamped",
    "/task": "std_msgs/msg/String",
    "/arm": "sensor_msgs/msg/JointState",
}


def q_of(t):
    return 0.1 * J + 0.3 * t


def v_of(t):
    return 0.3 + 0.2 * J * t


def wrench_of(t):
    return np.array([1 + t, 2 - t, -3 * t, 0.1 * t, 0.0, 0.5])


def pose_of(t):
    return np.array([0.4 + 0.01 * t, -0.2 * t, 0.05])


# --- writing recordings -----------------------------------------------------------------------


class Messages:
    """Builds the messages of one typestore (ROS 2 or ROS 1 headers)."""

    def __init__(self, store):
        self.store = store
        self.ros1 = "seq" in dict(store.fielddefs["std_msgs/msg/Header"][1])

    def _type(self, name):
        return self.store.types[name]

    def header(self, ns):
        stamp = self._type("builtin_interfaces/msg/Time")(sec=ns // 10**9, nanosec=ns % 10**9)
        extra = {"seq": 0} if self.ros1 else {}
        return self._type("std_msgs/msg/Header")(**extra, stamp=stamp, frame_id="")

    def joint_state(self, ns, q, v=None, names=JOINTS):
        empty = np.zeros(0)
        return self._type("sensor_msgs/msg/JointState")(
            header=self.header(ns),
            name=list(names),
            position=np.asarray(q, dtype=np.float64),
            velocity=empty if v is None else np.asarray(v, dtype=np.float64),
            effort=empty,
        )

    def wrench(self, ns, w):
        vec = self._type("geometry_msgs/msg/Vector3")
        wrench = self._type("geometry_msgs/msg/Wrench")(force=vec(*w[:3]), torque=vec(*w[3:]))
        return self._type("geometry_msgs/msg/WrenchStamped")(header=self.header(ns), wrench=wrench)

    def pose(self, ns, p):
        point = self._type("geometry_msgs/msg/Point")(*p)
        quat = self._type("geometry_msgs/msg/Quaternion")(0.0, 0.0, 0.0, 1.0)
        pose = self._type("geometry_msgs/msg/Pose")(position=point, orientation=quat)
        return self._type("geometry_msgs/msg/PoseStamped")(header=self.header(ns), pose=pose)

    def string(self, text):
        return self._type("std_msgs/msg/String")(data=text)


def recording(
    store=ROS2,
    seconds=2.0,
    joint_ms=4,
    wrench_ms=5,
    pose=False,
    labels=(),
    joint_times=None,
):
    """(log time ns, topic, message) sorted by log time: joints every ``joint_ms``, wrenches
    every ``wrench_ms``; ``labels`` are (seconds, text) on /task. Header stamps equal the log
    times unless ``joint_times`` gives the joint states' stamps (seconds)."""
    build = Messages(store)
    out = []
    joint_times = joint_times or [
        k * joint_ms / 1000 for k in range(int(seconds * 1000 / joint_ms) + 1)
    ]
    for k, t in enumerate(joint_times):
        log = T0 + k * joint_ms * MS
        ns = T0 + round(t * 1e9)
        out.append((log, "/joint_states", build.joint_state(ns, q_of(t), v_of(t))))
    for k in range(int(seconds * 1000 / wrench_ms) + 1):
        ns = T0 + k * wrench_ms * MS
        out.append((ns, "/wrench", build.wrench(ns, wrench_of(k * wrench_ms / 1000))))
        if pose:
            out.append((ns, "/pen_tip", build.pose(ns, pose_of(k * wrench_ms / 1000))))
    for t, text in labels:
        out.append((T0 + round(t * 1e9), "/task", build.string(text)))
    return sorted(out, key=lambda m: m[0])


def write_bag2(path, messages, storage=StoragePlugin.SQLITE3):
    with Writer2(path, version=9, storage_plugin=storage) as writer:
        topics = sorted({topic for _, topic, _ in messages})
        conn = {t: writer.add_connection(t, TYPES[t], typestore=ROS2) for t in topics}
        for ns, topic, message in messages:
            writer.write(conn[topic], ns, ROS2.serialize_cdr(message, TYPES[topic]))
    return path


def write_bag1(path, messages):
    path.parent.mkdir(parents=True, exist_ok=True)
    with Writer1(path) as writer:
        topics = sorted({topic for _, topic, _ in messages})
        conn = {t: writer.add_connection(t, TYPES[t], typestore=ROS1) for t in topics}
        for ns, topic, message in messages:
            writer.write(conn[topic], ns, ROS1.serialize_ros1(message, TYPES[topic]))
    return path


def write_plain_mcap(path, messages):
    """An MCAP file as another tool writes it: ros2 profile, ros2msg schemas, CDR messages."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as stream:
        writer = McapWriter(stream)
        writer.start(profile="ros2", library="test")
        channels = {}
        for topic in sorted({topic for _, topic, _ in messages}):
            msgdef = ROS2.generate_msgdef(TYPES[topic], ros_version=2)[0]
            schema = writer.register_schema(TYPES[topic], "ros2msg", msgdef.encode())
            channels[topic] = writer.register_channel(topic, "cdr", schema)
        for ns, topic, message in messages:
            data = bytes(ROS2.serialize_cdr(message, TYPES[topic]))
            writer.add_message(channels[topic], log_time=ns, data=data, publish_time=ns)
        writer.finish()
    return path


def write_mapping(path, text):
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def labelled_bag(tmp_path_factory):
    """2 s of joints (4 ms), wrenches (5 ms) and pen-tip poses; labels a at 0 s, b at 1 s, and
    an empty label (end of task) at 1.8 s."""
    labels = [(0.0, "a"), (1.0, "b"), (1.8, "")]
    root = tmp_path_factory.mktemp("bags")
    return write_bag2(root / "session1", recording(pose=True, labels=labels))


def expected_k(t):
    q = np.stack([q_of(x) for x in t], axis=1)
    v = np.stack([v_of(x) for x in t], axis=1)
    a = np.repeat((0.2 * J)[:, None], len(t), axis=1)
    w = np.stack([wrench_of(x) for x in t], axis=1)
    return np.concatenate([q, v, a, w])


# --- reading ------------------------------------------------------------------------------------


def test_label_topic_cuts_a_rosbag2_into_episodes_on_the_slot_grid(labelled_bag, tmp_path):
    mapping = write_mapping(
        tmp_path / "m.toml", '[joint_state]\n[wrench]\n[pose]\ntopic = "/pen_tip"\n'
    )
    dataset = import_bags([labelled_bag], BagConfig(load_mapping(mapping), label_topic="/task"))
    assert dataset.channels == PANDA_CHANNELS
    assert dataset.classes == ("a", "b")
    assert [e.label for e in dataset] == ["a", "b"]
    assert dataset.lengths.tolist() == [100, 80]  # [0, 1) and [1, 1.8) s in 10 ms slots
    for episode, start in zip(dataset, (0.0, 1.0), strict=True):
        t = start + np.arange(episode.length) * 0.01
        np.testing.assert_allclose(episode.t, t - start, atol=1e-12)
        np.testing.assert_allclose(episode.k, expected_k(t), atol=1e-9)
        np.testing.assert_allclose(episode.ee, np.stack([pose_of(x) for x in t], axis=1), atol=1e-9)
        assert episode.slot_period_s == 0.01 and episode.operator == "session1"
    assert dataset.metadata["units"]["q1"] == "rad" and dataset.metadata["units"]["fz"] == "N"


def test_the_seconds_before_the_first_label_are_reported_not_dropped_silently(tmp_path):
    bag = write_bag2(tmp_path / "late", recording(labels=[(0.5, "a"), (1.5, "")]))
    with pytest.warns(UserWarning, match=r"the 0\.500 s before the first label .* not imported"):
        dataset = import_bags([bag], BagConfig(label_topic="/task"))
    assert dataset.lengths.tolist() == [100]


def test_a_slot_period_too_fine_for_any_link_is_refused(labelled_bag):
    with pytest.raises(DataError, match=r"slot_period_s.*below 0\.0001 s"):
        BagConfig(label_topic="/task", slot_period_s=1e-7)


def test_default_mapping_and_slot_period_option(labelled_bag):
    dataset = import_bags([labelled_bag], BagConfig(label_topic="/task", slot_period_s=0.02))
    assert dataset.channels == PANDA_CHANNELS and not dataset.has_ee
    assert dataset.lengths.tolist() == [50, 40]
    t = 1.0 + np.arange(40) * 0.02
    np.testing.assert_allclose(dataset[1].k, expected_k(t), atol=1e-9)


def test_one_episode_per_bag_labelled_by_its_folder(tmp_path):
    bag = write_bag2(tmp_path / "circle" / "trial01", recording(seconds=0.5))
    dataset = import_bags([bag])
    assert dataset.classes == ("circle",) and dataset.lengths.tolist() == [51]
    assert import_bags([bag], BagConfig(label="loop")).classes == ("loop",)


def test_velocity_absent_gives_velocity_and_acceleration_by_differences(tmp_path):
    build = Messages(ROS2)
    messages = []
    for k in range(60):  # quadratic positions sampled on the 10 ms grid itself
        t, ns = k * 0.01, T0 + k * 10 * MS
        messages.append((ns, "/joint_states", build.joint_state(ns, 0.1 * J + 0.5 * J * t**2)))
    bag = write_bag2(tmp_path / "rec" / "quad", messages)
    mapping = mapping_from_dict({"joint_state": {}})
    episode = import_bags([bag], BagConfig(mapping))[0]
    t = np.arange(60) * 0.01
    v = 0.5 * J[:, None] * (2 * t - 0.01)  # backward difference of 0.5 j t^2 over one slot
    v[:, 0] = v[:, 1]
    np.testing.assert_allclose(episode.k[7:14], v, atol=1e-9)
    np.testing.assert_allclose(episode.k[14:21], np.repeat(J[:, None], 60, axis=1), atol=1e-6)


def test_mapping_picks_topics_joints_and_channel_names(tmp_path):
    build = Messages(ROS2)
    names = ["shoulder", "elbow", "wrist"]
    messages = [
        (
            T0 + k * 10 * MS,
            "/arm",
            build.joint_state(T0 + k * 10 * MS, [k, 2 * k, 3 * k], names=names),
        )
        for k in range(10)
    ]
    bag = write_bag2(tmp_path / "x" / "arm", messages)
    mapping = write_mapping(
        tmp_path / "arm.toml",
        'time = "log"\n[joint_state]\ntopic = "/arm"\njoints = ["wrist", "shoulder"]\n'
        'position = ["w", "s"]\nvelocity = []\nacceleration = []\n',
    )
    dataset = import_bags([bag], BagConfig(load_mapping(mapping)))
    assert dataset.channels == ("w", "s")
    np.testing.assert_allclose(dataset[0].k, [3 * np.arange(10), np.arange(10)], atol=1e-9)


def test_ros1_bag(tmp_path):
    bag = write_bag1(tmp_path / "wave" / "r1.bag", recording(ROS1, seconds=1.0))
    dataset = import_bags([bag])
    assert dataset.classes == ("wave",) and dataset.lengths.tolist() == [101]
    t = np.arange(101) * 0.01
    np.testing.assert_allclose(dataset[0].k, expected_k(t), atol=1e-9)


def test_plain_mcap_file_written_by_another_tool(tmp_path):
    path = write_plain_mcap(
        tmp_path / "wave" / "r.mcap", recording(seconds=1.0, labels=[(0.5, "w")])
    )
    dataset = import_bags([path], BagConfig(label_topic="/task"))
    assert dataset.classes == ("w",) and dataset.lengths.tolist() == [51]
    t = 0.5 + np.arange(51) * 0.01
    np.testing.assert_allclose(dataset[0].k, expected_k(t), atol=1e-9)


def test_rosbag2_with_mcap_storage_as_folder_and_as_file(tmp_path):
    bag = write_bag2(tmp_path / "m" / "bag", recording(seconds=1.0), StoragePlugin.MCAP)
    (inner,) = bag.glob("*.mcap")
    folder, file = (import_bags([p], BagConfig(label="x")) for p in (bag, inner))
    assert folder.lengths.tolist() == file.lengths.tolist() == [101]
    np.testing.assert_allclose(folder[0].k, file[0].k)
    np.testing.assert_allclose(folder[0].k, expected_k(np.arange(101) * 0.01), atol=1e-9)


def test_sidecar_csv_segments_several_bags(tmp_path):
    one = write_bag2(tmp_path / "one", recording(seconds=1.0))
    two = write_bag1(tmp_path / "two.bag", recording(ROS1, seconds=1.0))
    csv = tmp_path / "segments.csv"
    csv.write_text("start,end,label,bag\n0.0,0.5,a,one\n0.5,1.0,b,one\n0.2,0.6,a,two.bag\n")
    dataset = import_bags([one, two], BagConfig(segments=csv))
    assert [e.label for e in dataset] == ["a", "b", "a"]
    assert dataset.lengths.tolist() == [50, 50, 40]
    t = 0.2 + np.arange(40) * 0.01
    np.testing.assert_allclose(dataset[2].k, expected_k(t), atol=1e-9)


# --- bad input ------------------------------------------------------------------------------------


def expect(pattern, paths, **options):
    with pytest.raises(ModeswitchError, match=pattern) as info:
        import_bags(paths, BagConfig(**options))
    return str(info.value)


def test_missing_topic_lists_the_topics_the_bag_has(labelled_bag, tmp_path):
    mapping = mapping_from_dict({"joint_state": {"topic": "/franka/joint_states"}})
    message = expect(r"no topic '/franka/joint_states'", [labelled_bag], mapping=mapping)
    assert "/joint_states (sensor_msgs/msg/JointState)" in message
    assert "/wrench (geometry_msgs/msg/WrenchStamped)" in message
    expect(
        r"no topic '/label'.*the bag has .*/task \(std_msgs/msg/String\)",
        [labelled_bag],
        label_topic="/label",
    )


def test_message_type_that_does_not_fit(labelled_bag):
    mapping = mapping_from_dict({"joint_state": {"topic": "/wrench"}})
    expect(
        r"topic '/wrench' carries geometry_msgs/msg/WrenchStamped, "
        r"expected sensor_msgs/msg/JointState",
        [labelled_bag],
        mapping=mapping,
    )
    expect(
        r"topic '/joint_states' carries .*expected std_msgs/msg/String",
        [labelled_bag],
        label_topic="/joint_states",
    )


def test_joint_names_that_the_messages_lack(labelled_bag):
    mapping = mapping_from_dict(
        {
            "joint_state": {
                "joints": ["fr3_joint1"],
                "position": ["q"],
                "velocity": [],
                "acceleration": [],
            }
        }
    )
    expect(
        r"no joints \['fr3_joint1'\]; the message names \['panda_joint1'",
        [labelled_bag],
        mapping=mapping,
    )


def test_timestamps_that_go_backwards(tmp_path):
    stamps = [k * 0.004 for k in range(100)]
    stamps[50] = stamps[48]  # message 51's header stamp goes back by 8 ms
    bag = write_bag2(tmp_path / "r" / "back", recording(seconds=0.4, joint_times=stamps))
    expect(
        r"'/joint_states': timestamps must increase, but the header time goes back at "
        r"message 51: 0\.192000 s after 0\.196000 s",
        [bag],
    )


def test_gaps_longer_than_the_limit_are_reported_with_their_times(tmp_path):
    messages = [
        m for m in recording(seconds=1.0) if not (m[1] == "/wrench" and 0.3e9 < m[0] - T0 < 0.6e9)
    ]
    bag = write_bag2(tmp_path / "r" / "gap", messages)
    expect(
        r"'/wrench' has a gap longer than the limit of 0\.1 s "
        r".*0\.300 s from 0\.300 s to 0\.600 s",
        [bag],
    )
    assert len(import_bags([bag], BagConfig(max_gap_s=0.5))) == 1


def test_truncated_or_unreadable_recordings(tmp_path, labelled_bag):
    bag = write_bag1(tmp_path / "r" / "r1.bag", recording(ROS1, seconds=0.2))
    mcap = write_plain_mcap(tmp_path / "r" / "r.mcap", recording(seconds=0.2))
    for path in (bag, mcap):
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    expect(r"r1\.bag: cannot be read as a ROS 1 bag, it may be truncated", [bag])
    expect(r"r\.mcap: cannot be read as an? MCAP file, it may be truncated", [mcap])
    garbage = tmp_path / "g" / "x.db3"
    garbage.parent.mkdir()
    garbage.write_bytes(b"not a database" * 100)
    expect(r"x\.db3: cannot be read as a rosbag2 recording", [garbage])
    expect(r"missing\.bag: no such file", [tmp_path / "missing.bag"])
    expect(r"g: no metadata\.yaml, so not a complete rosbag2 folder", [tmp_path / "g"])
    (tmp_path / "empty").mkdir()
    expect(r"empty: not a recording", [tmp_path / "empty"])


def test_bad_mappings_name_the_key(tmp_path):
    cases = {
        "[joints]\n": r"field 'joints': unknown key",
        "[joint_state]\nposition = ['a']\n": r"field 'joint_state.position': 1 channel names",
        "[wrench]\nforce = ['f']\n": r"field 'wrench.force': 1 channel names, expected 3",
        "[joint_state]\nvelocity = ['fx','v2','v3','v4','v5','v6','v7']\n[wrench]\n": (
            r"\['fx'\] appear more than once"
        ),
        "time = 'bag'\n[wrench]\n": r"field 'time': 'bag'",
        "[pose]\n": r"gives no channels",
        "[wrench\n": r"not a valid TOML file",
    }
    for i, (text, pattern) in enumerate(cases.items()):
        path = write_mapping(tmp_path / f"m{i}.toml", text)
        with pytest.raises(
            DataError, match=rf"m{i}\.toml, {pattern}" if "field" in pattern else pattern
        ):
            load_mapping(path)


def test_bad_segments_files_and_options(labelled_bag, tmp_path):
    csv = tmp_path / "s.csv"
    csv.write_text("start,end,label\n0.0,0.5,a\n0.4,0.9,b\n")
    expect(r"segments overlap: row 3 of .*s\.csv starts before row 2", [labelled_bag], segments=csv)
    csv.write_text("start,stop,label\n0,1,a\n")
    expect(r"s\.csv, row 1: the columns are", [labelled_bag], segments=csv)
    csv.write_text("start,end,label\n0.5,0.2,a\n")
    expect(r"s\.csv, row 2: end 0\.2 is not after start 0\.5", [labelled_bag], segments=csv)
    csv.write_text("start,end,label\n1.5,2.5,a\n")  # the data end at 2.0 s
    expect(r"has a gap longer .* to 2\.500 s", [labelled_bag], segments=csv)
    expect(r"unknown label 'b'", [labelled_bag], label_topic="/task", classes=("a",))
    with pytest.raises(DataError, match="not both"):
        BagConfig(label_topic="/task", segments=csv)
    assert JointStateSource().channels == PANDA_CHANNELS[:21]


# --- the command line -----------------------------------------------------------------------------


def test_cli_imports_a_bag_and_writes_a_loadable_file(labelled_bag, tmp_path, capsys):
    out = tmp_path / "out.npz"
    code = main(
        ["dataset", "import", str(labelled_bag), "--label-topic", "/task", "--out", str(out)]
    )
    assert code == 0
    dataset = load_dataset(out)
    assert dataset.classes == ("a", "b") and dataset.lengths.tolist() == [100, 80]
    assert dataset.channels == PANDA_CHANNELS
    assert "wrote" in capsys.readouterr().out


def test_cli_bad_bag_is_one_line_and_exit_code_2(tmp_path, capsys):
    bag = tmp_path / "r" / "bad.bag"
    bag.parent.mkdir()
    bag.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 50)
    out = tmp_path / "out.npz"
    assert main(["dataset", "import", "--bag", str(bag), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("modeswitch: error: ") and err.count("\n") == 1
    assert "bad.bag" in err and "truncated" in err
    assert not out.exists()


def test_cli_refuses_bag_options_for_a_csv_folder(tmp_path, capsys):
    (tmp_path / "csv").mkdir()
    out = tmp_path / "out.npz"
    assert (
        main(["dataset", "import", str(tmp_path / "csv"), "--label-topic", "/t", "--out", str(out)])
        == 2
    )
    assert "--label-topic: for ROS bags and MCAP files only" in capsys.readouterr().err


# --- review: edge cases -------------------------------------------------------------------------


def _with_joint_values(messages, change):
    """``messages`` with each joint state rebuilt from change(t) -> (q, v) (None: no field)."""
    build = Messages(ROS2)
    out = []
    for ns, topic, message in messages:
        if topic == "/joint_states":
            q, v = change((ns - T0) / 1e9)
            message = build.joint_state(ns, q, v)
        out.append((ns, topic, message))
    return out


def test_differences_beyond_float32_name_the_bag_the_segment_and_the_channel(tmp_path):
    def change(t):  # positions within float32, but their difference over a slot is not
        q = q_of(t)
        q[3] = 3e38 if 0.2 < t < 0.25 else q[3]
        return q, None

    bag = write_bag2(tmp_path / "r" / "spike", _with_joint_values(recording(seconds=0.5), change))
    message = expect(r"spike: the whole bag: channel 'v4' reaches", [bag])
    assert "float32" in message and "difference" in message


def test_fields_the_mapping_leaves_out_are_not_read(tmp_path):
    def change(t):  # a driver that publishes NaN velocities
        return q_of(t), np.full(7, np.nan)

    bag = write_bag2(tmp_path / "r" / "nanvel", _with_joint_values(recording(seconds=0.5), change))
    expect(r"field 'velocity': message 1 .* holds nan", [bag])
    mapping = mapping_from_dict(
        {"joint_state": {"velocity": [], "acceleration": []}, "wrench": {"torque": []}}
    )
    dataset = import_bags([bag], BagConfig(mapping))
    assert dataset.channels == (*PANDA_CHANNELS[:7], "fx", "fy", "fz")
    t = np.arange(51) * 0.01
    np.testing.assert_allclose(dataset[0].k[:7], expected_k(t)[:7], atol=1e-9)


def test_a_bag_column_naming_two_of_the_bags_is_refused(tmp_path):
    one = write_bag2(tmp_path / "day1" / "trial", recording(seconds=1.0))
    two = write_bag2(tmp_path / "day2" / "trial", recording(seconds=1.0))
    csv = tmp_path / "segments.csv"
    csv.write_text("start,end,label,bag\n0.0,0.5,a,trial\n")
    expect(
        r"segments\.csv, column 'bag': row 2 of .*'trial' names 2 of the bags",
        [one, two],
        segments=csv,
    )


def _mcap(path, messages, schemaless=(), summary_channels=True):
    """A plain MCAP file; ``schemaless`` topics get no schema, and without
    ``summary_channels`` the summary lists the chunks but not the channels."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as stream:
        writer = McapWriter(stream, repeat_channels=summary_channels)
        writer.start(profile="ros2", library="test")
        channels = {}
        for topic in sorted({topic for _, topic, _ in messages}):
            schema = 0
            if topic not in schemaless:
                msgdef = ROS2.generate_msgdef(TYPES[topic], ros_version=2)[0]
                schema = writer.register_schema(TYPES[topic], "ros2msg", msgdef.encode())
            channels[topic] = writer.register_channel(topic, "cdr", schema)
        for ns, topic, message in messages:
            data = bytes(ROS2.serialize_cdr(message, TYPES[topic]))
            writer.add_message(channels[topic], log_time=ns, data=data, publish_time=ns)
        writer.finish()
    return path


def test_mcap_channel_without_a_schema_is_read_with_the_humble_type_the_mapping_names(tmp_path):
    path = _mcap(tmp_path / "w" / "r.mcap", recording(seconds=0.5), schemaless=("/wrench",))
    expect(r"no topic of type geometry_msgs/msg/WrenchStamped.*/wrench \(no schema\)", [path])
    mapping = mapping_from_dict({"joint_state": {}, "wrench": {"topic": "/wrench"}})
    dataset = import_bags([path], BagConfig(mapping))
    np.testing.assert_allclose(dataset[0].k, expected_k(np.arange(51) * 0.01), atol=1e-9)


def test_mcap_whose_summary_lists_no_channels_is_read_in_one_pass(tmp_path):
    path = _mcap(tmp_path / "w" / "r.mcap", recording(seconds=0.5), summary_channels=False)
    dataset = import_bags([path])
    np.testing.assert_allclose(dataset[0].k, expected_k(np.arange(51) * 0.01), atol=1e-9)


def test_a_topic_with_one_message(tmp_path):
    messages = [m for m in recording(seconds=0.5) if m[1] != "/wrench" or m[0] == T0]
    bag = write_bag2(tmp_path / "r" / "one", messages)
    expect(r"topic '/wrench' has a message; expected at least 2", [bag])


def test_the_same_bag_by_two_spellings_is_refused(tmp_path):
    bag = write_bag2(tmp_path / "lab" / "s1", recording(seconds=0.5))
    (tmp_path / "link").symlink_to(tmp_path / "lab")
    for other in (tmp_path / "lab" / ".." / "lab" / "s1", tmp_path / "link" / "s1"):
        expect(r"a bag is given more than once", [bag, other])


def test_a_rosbag2_folder_without_metadata_says_so(tmp_path, capsys):
    """An interrupted ``ros2 bag record`` leaves the storage file but no metadata.yaml; such a
    folder given positionally must not be taken for a CSV folder "with no .csv files"."""
    bag = write_bag2(tmp_path / "lab" / "s1", recording(seconds=0.5))
    (bag / "metadata.yaml").unlink()
    out = tmp_path / "out.npz"
    for argv in ([str(bag)], ["--bag", str(bag)]):
        assert main(["dataset", "import", *argv, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "s1: no metadata.yaml" in err and "'s1.db3'" in err and "reindex" in err, err
        assert err.count("\n") == 1 and not out.exists()
    assert len(import_bags([bag / "s1.db3"])) == 1  # the storage file itself is read
