#!/usr/bin/env python3
"""`pbrl-data convert --map` throughput on a ROS 2 recording, beside two decoders of the same
messages measured in the same run: mcap-ros2-support (pure Python) and roboto-mcap-codec (Rust,
CDR into Arrow record batches):

  tools/.venv/bin/python tools/bench_robot.py [--mb 1100] [--small-mb 200] [--pbrl-data PATH]
      [--pause PATTERN] [--keep DIR]

roboto-mcap-codec runs in its own venv, made once with
  python3 -m venv tools/.venv-bench-robot
  tools/.venv-bench-robot/bin/pip install --no-deps -r tools/requirements-bench-robot.txt

Writes a recording of /joint_states (sensor_msgs/msg/JointState, 7 joints, 500 Hz) and
/cmd_vel (geometry_msgs/msg/Twist, 100 Hz) of about --mb megabytes, and one of --small-mb
written the same way; converts each with a map (tick /cmd_vel, obs = positions and
velocities, action = the twist) under /usr/bin/time -v; and decodes every message of the large
one with mcap_ros2's DecoderFactory, and with roboto-mcap-codec (tools/.venv-bench-robot's
Python, one `open_mcap_file` cursor per channel, every field; timed inside that process, and
its rows counted). The recording pauses 2 s after every 10 s, so it holds one episode per
10 s (memory is bounded by an episode: the store's unit). Prints, as JSON, messages/s of the
three, the ratios pbrl/python and pbrl/roboto, pbrl-data's peak RSS on both logs and their
sizes. --pause PATTERN stops the processes `pgrep -f PATTERN` names (SIGSTOP) during each
timed part and always resumes them (SIGCONT). The issue's goal, on a log of >= 1 GB: at least
10x the Python decoder, not slower than roboto-mcap-codec, and peak RSS flat in the log's size.
"""
import argparse, contextlib, json, os, re, signal, subprocess, sys, tempfile, time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from make_robot_fixtures import JOINT_STATE, TWIST  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
ROBOTO_PY = ROOT / "tools/.venv-bench-robot/bin/python"
# argv: the recording, then its topics; prints {"rows": messages decoded, "s": decoding time}
ROBOTO = """import json, os, sys, time
import mcap_codec
path, rows = sys.argv[1], 0
with open(path, "rb") as f:
    def read_bytes(offset, length):
        f.seek(offset)
        return f.read(length)
    t0 = time.perf_counter()
    for topic in sys.argv[2:]:
        with mcap_codec.open_mcap_file(read_bytes, os.path.getsize(path), channel=mcap_codec.TopicName(topic), timestamp=mcap_codec.TimestampSource("message_log_time")) as cursor:
            rows += sum(batch.num_rows for batch in cursor)
    s = time.perf_counter() - t0
print(json.dumps({"rows": rows, "s": s}))
"""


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


@contextlib.contextmanager
def paused(pattern):
    """SIGSTOPs the processes `pgrep -f pattern` names (but this one and its ancestors) for the
    block, and SIGCONTs every one it stopped when the block ends, however it ends."""
    if not pattern:
        yield
        return
    mine, p = set(), os.getpid()
    while p > 1:  # this process and its ancestors, whose command lines may hold the pattern
        mine.add(p)
        p = int(Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[1])
    pids = [int(x) for x in subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True).stdout.split() if int(x) not in mine]
    stopped = []
    try:
        for p in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p, signal.SIGSTOP)
                stopped.append(p)
        yield
    finally:
        for p in stopped:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p, signal.SIGCONT)
        print(f"paused {stopped} ({pattern!r}) for the timed part", file=sys.stderr)


def convert(exe, rec, map_path, out, pause):
    """pbrl-data convert under /usr/bin/time -v: (seconds, peak RSS in bytes)"""
    subprocess.run(["rm", "-rf", str(out)])
    with paused(pause):
        t0 = time.time()
        p = subprocess.run(["/usr/bin/time", "-v", str(exe), "convert", str(rec), "--map", str(map_path), "-o", str(out), "-q"], capture_output=True, text=True)
        s = time.time() - t0
    if p.returncode != 0:
        raise SystemExit(p.stderr)
    subprocess.run(["rm", "-rf", str(out)])
    return s, int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr).group(1)) * 1024


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=float, default=1100)
    ap.add_argument("--small-mb", type=float, default=200, help="the smaller log, for peak RSS against the log's size")
    ap.add_argument("--pbrl-data", default=str(ROOT / "target/release/pbrl-data"))
    ap.add_argument("--pause", help="SIGSTOP the processes `pgrep -f PATTERN` names during the timed parts")
    ap.add_argument("--keep")
    a = ap.parse_args()
    exe = Path(a.pbrl_data).resolve()
    if not ROBOTO_PY.exists():
        raise SystemExit(f"no {ROBOTO_PY}: python3 -m venv tools/.venv-bench-robot && tools/.venv-bench-robot/bin/pip install --no-deps -r tools/requirements-bench-robot.txt")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # so that `paused` resumes what it stopped
    signal.signal(signal.SIGHUP, lambda *_: sys.exit(129))
    d = Path(a.keep or tempfile.mkdtemp(prefix="bench-robot-"))
    d.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    try:
        rec, small = d / "run.mcap", d / "small.mcap"
        t0 = time.time()
        n = write(rec, a.mb)
        print(f"wrote {rec}: {n} messages, {rec.stat().st_size / 1e6:.0f} MB in {time.time() - t0:.0f} s", file=sys.stderr)
        t0 = time.time()
        n_small = write(small, a.small_mb)
        print(f"wrote {small}: {n_small} messages, {small.stat().st_size / 1e6:.0f} MB in {time.time() - t0:.0f} s", file=sys.stderr)
        (d / "map.toml").write_text('[tick]\ntopic = "/cmd_vel"\n[[obs]]\ntopic = "/joint_states"\nfield = "position"\n[[obs]]\ntopic = "/joint_states"\nfield = "velocity"\n[[action]]\ntopic = "/cmd_vel"\nfield = "linear"\n[[action]]\ntopic = "/cmd_vel"\nfield = "angular"\n[align]\nmax_staleness_ms = 5.0\n')
        rust_s, rss = convert(exe, rec, d / "map.toml", d / "store", a.pause)
        small_s, small_rss = convert(exe, small, d / "map.toml", d / "store-small", a.pause)
        print(f"pbrl-data: {rust_s:.1f} s, {small_s:.1f} s on the small log", file=sys.stderr)
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory
        with open(rec, "rb") as f:
            topics = sorted({c.topic for c in make_reader(f).get_summary().channels.values()})
        with paused(a.pause):
            p = subprocess.run([str(ROBOTO_PY), "-c", ROBOTO, str(rec), *topics], capture_output=True, text=True)
        if p.returncode != 0:
            raise SystemExit(p.stderr)
        roboto = json.loads(p.stdout.strip().splitlines()[-1])
        assert roboto["rows"] == n, (roboto["rows"], n)
        roboto_s = roboto["s"]
        print(f"roboto-mcap-codec: {roboto_s:.1f} s", file=sys.stderr)
        with paused(a.pause):
            t0 = time.time()
            with open(rec, "rb") as f:
                k = sum(1 for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(log_time_order=False))
            py_s = time.time() - t0
        assert k == n, (k, n)
        r = {"messages": n, "megabytes": round(rec.stat().st_size / 1e6), "pbrl_data_msgs_per_s": round(n / rust_s), "python_mcap_ros2_msgs_per_s": round(n / py_s), "roboto_mcap_codec_msgs_per_s": round(n / roboto_s), "ratio_python": round(py_s / rust_s, 2), "ratio_roboto": round(roboto_s / rust_s, 2), "pbrl_data_peak_rss_mb": round(rss / 1e6), "small_messages": n_small, "small_megabytes": round(small.stat().st_size / 1e6), "small_pbrl_data_msgs_per_s": round(n_small / small_s), "small_pbrl_data_peak_rss_mb": round(small_rss / 1e6)}
        print(f"in {time.time() - t_start:.0f} s", file=sys.stderr)
        print(json.dumps(r))
    finally:
        if not a.keep:
            subprocess.run(["rm", "-rf", str(d)])


if __name__ == "__main__":
    main()
