#!/usr/bin/env python3
"""`pbrl-data convert --map` throughput on a ROS 2 recording, beside the pure-Python decoder of
the same messages (mcap-ros2-support), measured in the same run:

  tools/.venv/bin/python tools/bench_robot.py [--mb 300] [--keep DIR]

Writes a recording of /joint_states (sensor_msgs/msg/JointState, 7 joints, 500 Hz) and
/cmd_vel (geometry_msgs/msg/Twist, 100 Hz) of about --mb megabytes, converts it with a map
(tick /cmd_vel, obs = positions and velocities, action = the twist), and decodes every message
with mcap_ros2's DecoderFactory. The recording pauses 2 s after every 10 s, so it holds
one episode per 10 s (memory is bounded by an episode: the store's unit). Prints messages/s of both, their ratio, and pbrl-data's peak
RSS (/usr/bin/time -v). The issue's goal: at least 10x the Python decoder.
"""
import argparse, json, os, re, subprocess, sys, tempfile, time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from make_robot_fixtures import JOINT_STATE, TWIST  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def write(path, mb):
    from mcap_ros2.writer import Writer
    n = 0
    with open(path, "wb") as f:
        w = Writer(f)
        js = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
        tw = w.register_msgdef("geometry_msgs/msg/Twist", TWIST)
        t, i = 1_700_000_000_000_000_000, 0
        names = [f"joint{k}" for k in range(7)]
        while f.tell() < mb * 1e6:
            for _ in range(5000):
                w.write_message(topic="/joint_states", schema=js, message={"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "base"}, "name": names, "position": [0.001 * i] * 7, "velocity": [0.5] * 7, "effort": [0.0] * 7}, log_time=t, publish_time=t)
                n += 1
                if i % 5 == 0:
                    w.write_message(topic="/cmd_vel", schema=tw, message={"linear": {"x": 0.1, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.01 * i}}, log_time=t + 1000, publish_time=t + 1000)
                    n += 1
                t += 2_000_000
                i += 1
            t += 2_000_000_000  # a 2 s pause after every 10 s: one episode each (gap_ms 1000)
        w.finish()
    return n


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=float, default=300)
    ap.add_argument("--keep")
    a = ap.parse_args()
    d = Path(a.keep or tempfile.mkdtemp(prefix="bench-robot-"))
    d.mkdir(parents=True, exist_ok=True)
    rec = d / "run.mcap"
    t0 = time.time()
    n = write(rec, a.mb)
    print(f"wrote {rec}: {n} messages, {rec.stat().st_size / 1e6:.0f} MB in {time.time() - t0:.0f} s", file=sys.stderr)
    (d / "map.toml").write_text('[tick]\ntopic = "/cmd_vel"\n[[obs]]\ntopic = "/joint_states"\nfield = "position"\n[[obs]]\ntopic = "/joint_states"\nfield = "velocity"\n[[action]]\ntopic = "/cmd_vel"\nfield = "linear"\n[[action]]\ntopic = "/cmd_vel"\nfield = "angular"\n[align]\nmax_staleness_ms = 5.0\n')
    out = d / "store"
    subprocess.run(["rm", "-rf", str(out)])
    t0 = time.time()
    p = subprocess.run(["/usr/bin/time", "-v", str(ROOT / "target/release/pbrl-data"), "convert", str(rec), "--map", str(d / "map.toml"), "-o", str(out), "-q"], capture_output=True, text=True)
    rust_s = time.time() - t0
    if p.returncode != 0:
        raise SystemExit(p.stderr)
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr).group(1)) * 1024
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    t0 = time.time()
    with open(rec, "rb") as f:
        k = sum(1 for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(log_time_order=False))
    py_s = time.time() - t0
    assert k == n, (k, n)
    r = {"messages": n, "megabytes": round(rec.stat().st_size / 1e6), "pbrl_data_msgs_per_s": round(n / rust_s), "python_mcap_ros2_msgs_per_s": round(n / py_s), "ratio": round(py_s / rust_s, 2), "pbrl_data_peak_rss_mb": round(rss / 1e6)}
    print(json.dumps(r))
    if not a.keep:
        subprocess.run(["rm", "-rf", str(d)])


if __name__ == "__main__":
    main()
