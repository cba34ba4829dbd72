#!/usr/bin/env python3
"""Writes the robot-log fixtures under fixtures/robot/ with the official MCAP writers, and
fixtures/robot/expected.json: what `pbrl-data inspect` must report for each file, computed
here from the messages written.

    tools/.venv/bin/python tools/make_robot_fixtures.py

* ros2.mcap (mcap-ros2-support): /joint_states (sensor_msgs/msg/JointState, 50 Hz, 2 s, one
  message dropped) and /cmd_vel (geometry_msgs/msg/Twist, 10 Hz), with the ROS 2 message
  definitions as the schema text (ros2msg, CDR), as `ros2 bag record` stores them;
* ros2_jump.mcap (mcap-ros2-support): the same two topics for 1 s, whose clock jumps back by
  0.3 s after 0.6 s (a restarted clock), as a recorder whose time source was reset writes it;
* json.mcap (mcap): /odom as JSON messages with a jsonschema schema, 20 Hz;
* status.mcap (mcap-ros2-support): /joint_states (50 Hz) and /cmd_vel (10 Hz) for 3 s, with
  /task_status (std_msgs/msg/Bool, 5 Hz, 1 ms after each 200 ms; true at 1.0 and 1.2 s) and
  /episode_start (std_msgs/msg/String, one message at 2.05 s), for the map's termination field
  and episode marker;
* camera.mcap (mcap-ros2-support): /joint_states (50 Hz) and /cmd_vel (10 Hz) as in ros2.mcap
  for 2 s, with /camera/image/compressed (sensor_msgs/msg/CompressedImage, 10 Hz, 32x24 JPEG
  frames of a moving square written by Pillow, 2 ms before each /cmd_vel); camera_frames.npy
  holds every frame as Pillow decodes it (uint8, frames x 24 x 32 x 3), the independent
  expectation of the labelling page's clips;
* camera_json.mcap (mcap): a Foxglove JSON log, /camera (foxglove.CompressedImage by
  Foxglove's published JSON schema, whose `data` is a base64 string, 10 Hz, the frames of
  camera.mcap) and /odom (JSON, 20 Hz, 1 ms after each 50 ms);
* foxglove.mcap (mcap-protobuf-support, Foxglove's published protobuf schemas from
  foxglove-schemas-protobuf): /tip (foxglove.PoseInFrame, 20 Hz) and /target
  (foxglove.Point3InFrame, 10 Hz), protobuf messages with FileDescriptorSet schemas.
Times are fixed, so the bytes are the same on every run (the writers stamp no clock).
"""
import argparse
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "fixtures" / "robot"

JOINT_STATE = """# This is a message that holds data to describe the state of a set of torque controlled joints.
std_msgs/Header header

string[] name
float64[] position
float64[] velocity
float64[] effort

================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id

================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""

TWIST = """# This expresses velocity in free space broken into its linear and angular parts.
Vector3  linear
Vector3  angular

================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
"""


ARM_EXPECTED = {
    "/joint_states": {"schema": "sensor_msgs/msg/JointState", "schema_encoding": "ros2msg", "message_encoding": "cdr",
                      "fields": [["header", "std_msgs/Header"], ["name", "string[]"], ["position", "float64[]"], ["velocity", "float64[]"], ["effort", "float64[]"]]},
    "/cmd_vel": {"schema": "geometry_msgs/msg/Twist", "schema_encoding": "ros2msg", "message_encoding": "cdr", "fields": [["linear", "Vector3"], ["angular", "Vector3"]]},
}


class ArmLog:
    """A ROS 2 recording (mcap-ros2-support's writer) with the arm's two topics every fixture
    has, /joint_states (JointState: position 0.01·i, −0.02·i) and /cmd_vel (Twist: linear.x
    0.1·i, angular.z 0.05·i) for message i, registered first; it counts what is written for
    expected.json."""

    def __init__(self, f):
        from mcap_ros2.writer import Writer

        self.w = Writer(f)
        self.js = self.w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
        self.tw = self.w.register_msgdef("geometry_msgs/msg/Twist", TWIST)
        self.times = {}

    def write(self, topic, schema, msg, t):
        self.w.write_message(topic=topic, schema=schema, message=msg, log_time=t, publish_time=t)
        self.times.setdefault(topic, []).append(t)

    def arm(self, t, topic, i):
        """Writes message i of /joint_states or /cmd_vel at t."""
        if topic == "/joint_states":
            msg = {"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "base"}, "name": ["j0", "j1"], "position": [0.01 * i, -0.02 * i], "velocity": [0.5, -1.0], "effort": [0.0, 0.0]}
            self.write(topic, self.js, msg, t)
        else:
            assert topic == "/cmd_vel", topic
            self.write(topic, self.tw, {"linear": {"x": 0.1 * i, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.05 * i}}, t)

    def expected(self, topics=None):
        """What inspect must report: the arm's topics and `topics` (name: schema, encodings, fields)."""
        self.w.finish()
        described = {**ARM_EXPECTED, **(topics or {})}
        return {
            "topics": {k: {**described[k], "messages": len(v)} for k, v in self.times.items()},
            "start_ns": min(min(v) for v in self.times.values()),
            "end_ns": max(max(v) for v in self.times.values()),
            "rates_hz": {k: ((len(v) - 1) / ((max(v) - min(v)) / 1e9) if len(v) > 1 else None) for k, v in self.times.items()},
        }


def ros2(path, jump=False):
    with open(path, "wb") as f:
        log = ArmLog(f)
        t0 = 1_700_000_000_000_000_000
        events = []
        for i in range(50 if jump else 100):  # 50 Hz for 2 s (1 s with the jump)
            if i == 37 and not jump:
                continue  # a dropped message
            events.append((t0 + i * 20_000_000, "/joint_states", i))
        for i in range(10 if jump else 20):  # 10 Hz
            events.append((t0 + i * 100_000_000 + 5_000_000, "/cmd_vel", i))
        events.sort()
        if jump:  # written in order, stamped by a clock set back 0.3 s at 0.6 s
            events = [(t - 300_000_000 if t >= t0 + 600_000_000 else t, topic, i) for t, topic, i in events]
        for t, topic, i in events:
            log.arm(t, topic, i)
        return log.expected()


COMPRESSED_IMAGE = """# This message contains a compressed image.
std_msgs/Header header # Header timestamp should be acquisition time of image
string format                # Specifies the format of the data
                             #   Acceptable values:
                             #     jpeg, png, tiff
uint8[] data                 # Compressed image buffer

================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id

================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""


def status(path):
    with open(path, "wb") as f:
        log = ArmLog(f)
        bo = log.w.register_msgdef("std_msgs/msg/Bool", "bool data\n")
        st = log.w.register_msgdef("std_msgs/msg/String", "string data\n")
        t0 = 1_700_000_000_000_000_000
        events = [(t0 + i * 20_000_000, "/joint_states", i) for i in range(150)]
        events += [(t0 + i * 100_000_000 + 5_000_000, "/cmd_vel", i) for i in range(30)]
        events += [(t0 + k * 200_000_000 + 1_000_000, "/task_status", k) for k in range(15)]
        events += [(t0 + 2_050_000_000, "/episode_start", 0)]
        for t, topic, i in sorted(events):
            if topic == "/task_status":
                log.write(topic, bo, {"data": i in (5, 6)}, t)
            elif topic == "/episode_start":
                log.write(topic, st, {"data": "start"}, t)
            else:
                log.arm(t, topic, i)
        return log.expected({
            "/task_status": {"schema": "std_msgs/msg/Bool", "schema_encoding": "ros2msg", "message_encoding": "cdr", "fields": [["data", "bool"]]},
            "/episode_start": {"schema": "std_msgs/msg/String", "schema_encoding": "ros2msg", "message_encoding": "cdr", "fields": [["data", "string"]]},
        })


def camera_frame(i):
    """Frame i: a 6x6 square crossing a 32x24 gradient, as JPEG bytes."""
    import io

    import numpy as np
    from PIL import Image

    y, x = np.mgrid[0:24, 0:32]
    img = np.stack([x * 8, y * 10, np.full_like(x, 60)], -1).astype(np.uint8)
    c = (2 + i) % 26
    img[9:15, c : c + 6] = (250, 240, 20)
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="JPEG", quality=90)
    return buf.getvalue()


def camera(path):
    import io

    import numpy as np
    from PIL import Image

    decoded = []
    with open(path, "wb") as f:
        log = ArmLog(f)
        ci = log.w.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED_IMAGE)
        t0 = 1_700_000_000_000_000_000
        events = [(t0 + i * 20_000_000, "/joint_states", i) for i in range(100)]
        events += [(t0 + i * 100_000_000 + 5_000_000, "/cmd_vel", i) for i in range(20)]
        events += [(t0 + i * 100_000_000 + 3_000_000, "/camera/image/compressed", i) for i in range(20)]
        for t, topic, i in sorted(events):
            if topic == "/camera/image/compressed":
                jpeg = camera_frame(i)
                decoded.append(np.asarray(Image.open(io.BytesIO(jpeg)).convert("RGB")))
                log.write(topic, ci, {"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "camera"}, "format": "jpeg", "data": jpeg}, t)
            else:
                log.arm(t, topic, i)
        expected = log.expected({"/camera/image/compressed": {"schema": "sensor_msgs/msg/CompressedImage", "schema_encoding": "ros2msg", "message_encoding": "cdr",
                                                              "fields": [["header", "std_msgs/Header"], ["format", "string"], ["data", "uint8[]"]]}})
    np.save(OUT / "camera_frames.npy", np.stack(decoded))
    return expected


def json_log(path):
    from mcap.writer import Writer

    schema = {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "theta": {"type": "number"}, "stamp": {"type": "integer"}}}
    times = []
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="pbrl fixtures")
        sid = w.register_schema(name="Odometry2D", encoding="jsonschema", data=json.dumps(schema).encode())
        cid = w.register_channel(topic="/odom", message_encoding="json", schema_id=sid)
        t0 = 1_700_000_000_000_000_000
        for i in range(40):  # 20 Hz
            t = t0 + i * 50_000_000
            w.add_message(channel_id=cid, log_time=t, publish_time=t, sequence=i, data=json.dumps({"x": 0.01 * i, "y": 0.0, "theta": 0.001 * i, "stamp": t}).encode())
            times.append(t)
        w.finish()
    return {
        "topics": {"/odom": {"schema": "Odometry2D", "schema_encoding": "jsonschema", "message_encoding": "json", "messages": len(times),
                             "fields": [["x", "number"], ["y", "number"], ["theta", "number"], ["stamp", "integer"]]}},
        "start_ns": times[0],
        "end_ns": times[-1],
        "rates_hz": {"/odom": (len(times) - 1) / ((times[-1] - times[0]) / 1e9)},
    }


# foxglove.CompressedImage as Foxglove publishes it for JSON (schemas/jsonschema in
# foxglove/schemas): bytes as a base64 string
FOXGLOVE_COMPRESSED_IMAGE = {
    "title": "foxglove.CompressedImage",
    "description": "A compressed image",
    "$comment": "Generated by https://github.com/foxglove/schemas",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}, "description": "Timestamp of image"},
        "frame_id": {"type": "string", "description": "Frame of reference for the image."},
        "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
        "format": {"type": "string", "description": "Image format"},
    },
}


def camera_json(path):
    import base64

    from mcap.writer import Writer

    schema = {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "theta": {"type": "number"}}}
    times = {"/camera": [], "/odom": []}
    t0 = 1_700_000_000_000_000_000
    events = [(t0 + i * 100_000_000, "/camera", i) for i in range(20)] + [(t0 + i * 50_000_000 + 1_000_000, "/odom", i) for i in range(40)]
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="pbrl fixtures")
        cam = w.register_channel(topic="/camera", message_encoding="json", schema_id=w.register_schema(name="foxglove.CompressedImage", encoding="jsonschema", data=json.dumps(FOXGLOVE_COMPRESSED_IMAGE).encode()))
        odom = w.register_channel(topic="/odom", message_encoding="json", schema_id=w.register_schema(name="Odometry2D", encoding="jsonschema", data=json.dumps(schema).encode()))
        for k, (t, topic, i) in enumerate(sorted(events)):
            if topic == "/camera":
                msg = {"timestamp": {"sec": t // 10**9, "nsec": t % 10**9}, "frame_id": "camera", "data": base64.b64encode(camera_frame(i)).decode(), "format": "jpeg"}
                w.add_message(channel_id=cam, log_time=t, publish_time=t, sequence=k, data=json.dumps(msg).encode())
            else:
                w.add_message(channel_id=odom, log_time=t, publish_time=t, sequence=k, data=json.dumps({"x": 0.01 * i, "y": 0.0, "theta": 0.001 * i}).encode())
            times[topic].append(t)
        w.finish()
    return {
        "topics": {
            "/camera": {"schema": "foxglove.CompressedImage", "schema_encoding": "jsonschema", "message_encoding": "json", "messages": len(times["/camera"]),
                        "fields": [["timestamp", "time"], ["frame_id", "string"], ["data", "bytes (base64)"], ["format", "string"]]},
            "/odom": {"schema": "Odometry2D", "schema_encoding": "jsonschema", "message_encoding": "json", "messages": len(times["/odom"]),
                      "fields": [["x", "number"], ["y", "number"], ["theta", "number"]]},
        },
        "start_ns": min(min(v) for v in times.values()),
        "end_ns": max(max(v) for v in times.values()),
        "rates_hz": {k: (len(v) - 1) / ((max(v) - min(v)) / 1e9) for k, v in times.items()},
    }


def foxglove(path):
    from foxglove_schemas_protobuf.Point3InFrame_pb2 import Point3InFrame
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from mcap_protobuf.writer import Writer

    t0 = 1_700_000_000_000_000_000
    times = {"/tip": [], "/target": []}
    events = [(t0 + i * 50_000_000, "/tip", i) for i in range(40)] + [(t0 + i * 100_000_000 + 10_000_000, "/target", i) for i in range(20)]
    events.sort()
    with open(path, "wb") as f:
        w = Writer(f)
        for t, topic, i in events:
            if topic == "/tip":
                m = PoseInFrame(frame_id="base")
                m.timestamp.FromNanoseconds(t)
                m.pose.position.x, m.pose.position.y, m.pose.position.z = 0.01 * i, -0.005 * i, 0.3
                m.pose.orientation.w = 1.0
            else:
                m = Point3InFrame(frame_id="base")
                m.timestamp.FromNanoseconds(t)
                m.point.x, m.point.y = 0.02 * i, 0.1
            w.write_message(topic=topic, message=m, log_time=t, publish_time=t)
            times[topic].append(t)
        w.finish()
    return {
        "topics": {
            "/tip": {"schema": "foxglove.PoseInFrame", "schema_encoding": "protobuf", "message_encoding": "protobuf", "messages": len(times["/tip"]),
                     "fields": [["timestamp", "google.protobuf.Timestamp"], ["frame_id", "string"], ["pose", "foxglove.Pose"]]},
            "/target": {"schema": "foxglove.Point3InFrame", "schema_encoding": "protobuf", "message_encoding": "protobuf", "messages": len(times["/target"]),
                        "fields": [["timestamp", "google.protobuf.Timestamp"], ["frame_id", "string"], ["point", "foxglove.Point3"]]},
        },
        "start_ns": min(min(v) for v in times.values()),
        "end_ns": max(max(v) for v in times.values()),
        "rates_hz": {k: (len(v) - 1) / ((max(v) - min(v)) / 1e9) for k, v in times.items()},
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    expected = {"ros2.mcap": ros2(OUT / "ros2.mcap"), "ros2_jump.mcap": ros2(OUT / "ros2_jump.mcap", jump=True), "json.mcap": json_log(OUT / "json.mcap"), "camera.mcap": camera(OUT / "camera.mcap"), "camera_json.mcap": camera_json(OUT / "camera_json.mcap"), "status.mcap": status(OUT / "status.mcap"), "foxglove.mcap": foxglove(OUT / "foxglove.mcap")}
    (OUT / "expected.json").write_text(json.dumps(expected, indent=1) + "\n")
    print("wrote", ", ".join(sorted(p.name for p in OUT.iterdir())), f"({sum(p.stat().st_size for p in OUT.iterdir()) / 1e3:.1f} kB)")


if __name__ == "__main__":
    main()
