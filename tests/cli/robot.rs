//! `inspect` on MCAP recordings that are not pbrl stores (tools/make_robot_fixtures.py writes
//! them with the official writers: a ROS 2 bag with CDR messages and ros2msg schemas, and a
//! JSON log): topics, schemas, encodings, counts, rates, span and schema fields as
//! fixtures/robot/expected.json computes them from the messages written.
use crate::util::*;

#[test]
fn inspect_reports_what_a_map_needs_of_a_recording() {
    let expected: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(fixture("robot/expected.json")).unwrap()).unwrap();
    for (file, want) in expected.as_object().unwrap() {
        let j: serde_json::Value = serde_json::from_slice(&ok(&[&"inspect", &fixture(&format!("robot/{file}")), &"--json"]).stdout).unwrap();
        let r = &j["recording"];
        assert_eq!(j["kind"], "mcap recording", "{file}");
        assert_eq!((&r["start_ns"], &r["end_ns"]), (&want["start_ns"], &want["end_ns"]), "{file}");
        let topics = r["topics"].as_array().unwrap();
        assert_eq!(topics.len(), want["topics"].as_object().unwrap().len(), "{file}");
        for t in topics {
            let name = t["topic"].as_str().unwrap();
            let w = &want["topics"][name];
            for k in ["schema", "schema_encoding", "message_encoding", "messages"] {
                assert_eq!(t[k], w[k], "{file} {name} {k}");
            }
            match want["rates_hz"][name].as_f64() {
                Some(wr) => {
                    let rate = t["rate_hz"].as_f64().unwrap();
                    assert!((rate - wr).abs() <= 1e-9 * wr, "{file} {name}: rate {rate} vs {wr}");
                }
                None => assert!(t["rate_hz"].is_null(), "{file} {name}: a rate of one message"),
            }
            let mut fields: Vec<(String, String)> = serde_json::from_value(t["fields"].clone()).unwrap();
            let mut wf: Vec<(String, String)> = serde_json::from_value(w["fields"].clone()).unwrap();
            fields.sort();
            wf.sort();
            assert_eq!(fields, wf, "{file} {name}");
        }
    }
    // the text form names every topic and its fields
    let text = String::from_utf8(ok(&[&"inspect", &fixture("robot/ros2.mcap")]).stdout).unwrap();
    assert!(text.contains("/joint_states") && text.contains("sensor_msgs/msg/JointState") && text.contains("position: float64[]") && text.contains("49.49 Hz"), "{text}");
    // a pbrl store in MCAP is still inspected as a store
    let text = String::from_utf8(ok(&[&"inspect", &fixture("mcap/foreign_python.mcap")]).stdout).unwrap();
    assert!(text.contains("pbrl mcap store"), "{text}");
}

/// The alignment rule of `convert --map`, recomputed in Python from the messages as the
/// official decoder (mcap-ros2-support) reads them, for each recording and map; the store's
/// rows must equal it bit for bit (float32).
const ALIGN_CHECK: &str = r#"
import sys, json, tomllib, numpy as np
sys.path.insert(0, 'tools')
from check_store import read_store
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
rec, mapfile, store = sys.argv[1:4]
m = tomllib.load(open(mapfile, 'rb'))
stale, gap = m.get('align', {}).get('max_staleness_ms', 100.0) * 1e6, m.get('episodes', {}).get('gap_ms', 1000.0) * 1e6
fields = [('obs', f) for f in m['obs']] + [('action', f) for f in m['action']]
method = m.get('align', {}).get('method', 'last')
def get(msg, path):
    for p in path.split('.'):
        name, _, idx = p.partition('[')
        msg = msg[name] if isinstance(msg, dict) else getattr(msg, name)
        if idx: msg = msg[int(idx.rstrip(']'))]
    return flat(msg)
def flat(x):
    if hasattr(x, 'DESCRIPTOR'): return [v for f in x.DESCRIPTOR.fields for v in flat(getattr(x, f.name))]
    if hasattr(x, '__slots__') and not isinstance(x, (str, bytes)): return [v for k in x.__slots__ for v in flat(getattr(x, k))]
    if hasattr(x, '__len__') and not isinstance(x, (str, bytes)): return [v for i in x for v in flat(i)]
    return [x]
eps, cur, last, prev_t, prev_tick, in_terminal = [], [], {}, None, None, False
term_f = m.get('termination'); marker = m.get('episodes', {}).get('marker')
def end():
    global cur
    if len(cur) >= 2: eps.append(cur)
    cur = []
def tick(tau, pos):
    global prev_tick
    if prev_tick is not None and (tau < prev_tick or tau - prev_tick > gap): end()
    prev_tick = tau
    row = {'obs': [], 'action': []}
    for part, f in fields:
        lt = last.get(f['topic'])
        if lt is None or lt[0] > tau or tau - lt[0] > stale:
            if m.get('align', {}).get('on_stale', 'split') == 'split': end()
            return
        v = get(lt[1], f['field'])
        if f.get('method', method) == 'linear' and lt[0] < tau:
            # interpolated: the topic's next message, looked up ahead in the whole file
            nxt = next_of(f['topic'], pos)
            if nxt is None or nxt[0] - tau > stale:
                if m.get('align', {}).get('on_stale', 'split') == 'split': end()
                return
            w = (tau - lt[0]) / (nxt[0] - lt[0])
            v = [a + (b - a) * w for a, b in zip(v, get(nxt[2], f['field']))]
        row[part] += v
    global in_terminal
    # the termination status: its last value at or before the tick, never stale
    if term_f and term_f['topic'] in last and get(last[term_f['topic']][1], term_f['field'])[0]:
        if in_terminal: return
        in_terminal = True
        row['done'] = True
        cur.append(row); end(); return
    in_terminal = False
    cur.append(row)
rate = m['tick'].get('rate_hz'); clock = None
with open(rec, 'rb') as fh:
    msgs = [(message.log_time, channel.topic, decoded) for schema, channel, message, decoded in make_reader(fh, decoder_factories=[DecoderFactory(), ProtobufDecoders()]).iter_decoded_messages(log_time_order=False)]
def next_of(topic, pos):
    # the first message of the topic at or after file position pos, before the clock goes back
    for j in range(pos, len(msgs)):
        if j > 0 and msgs[j][0] < msgs[j - 1][0]: return None
        if msgs[j][1] == topic: return msgs[j]
    return None
for i, (t, topic, decoded) in enumerate(msgs):
    if prev_t is not None and t < prev_t: end()
    prev_t = t
    if rate:
        clock = t if clock is None else clock
        while clock < t:
            tick(clock, i); clock += int(1e9 / rate)
    if topic == marker: end()
    last[topic] = (t, decoded)
    if topic == m['tick'].get('topic'): tick(t, i + 1)
end()
_, _, got = read_store(store)
assert len(got) == len(eps), (len(got), len(eps))
for g, e in zip(got, eps):
    obs = np.array([r['obs'] for r in e], np.float32); act = np.array([r['action'] for r in e], np.float32)
    assert np.array_equal(g['obs'], obs[:-1]) and np.array_equal(g['next_obs'], obs[1:]) and np.array_equal(g['action'], act[:-1]), g['episode_id']
    done = bool(e[-1].get('done'))
    assert not g['terminated'][:-1].any() and not g['truncated'][:-1].any(), g['episode_id']
    assert g['terminated'][-1] == done and g['truncated'][-1] == (not done), g['episode_id']
print(json.dumps([(len(e) - 1) * (-1 if e[-1].get('done') else 1) for e in eps]))
"#;

fn write_map(dir: &std::path::Path, name: &str, text: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

const STATES: &str = "[[obs]]\ntopic = \"/joint_states\"\nfield = \"position\"\n[[action]]\ntopic = \"/joint_states\"\nfield = \"velocity[1]\"\n";

const JOINTS: &str = "[[obs]]\ntopic = \"/joint_states\"\nfield = \"position\"\n[[obs]]\ntopic = \"/joint_states\"\nfield = \"velocity\"\n[[action]]\ntopic = \"/cmd_vel\"\nfield = \"linear.x\"\n[[action]]\ntopic = \"/cmd_vel\"\nfield = \"angular.z\"\n";

#[test]
fn recordings_convert_by_a_topic_map_as_the_alignment_rule_says() {
    let dir = tmp();
    let d = dir.path();
    for (name, rec, map, want) in [
        // a step at every /cmd_vel message (10 Hz): the dropped /joint_states message is never the last one before a tick
        ("by-topic", "ros2.mcap", format!("env = \"robot:fixture\"\n[tick]\ntopic = \"/cmd_vel\"\n{JOINTS}[align]\nmax_staleness_ms = 15.0\n"), "[19]"),
        // a 50 Hz clock over /joint_states alone: the tick at the dropped message finds a value
        // 20 ms old, stale: two episodes (the last message's own tick never comes: no later message)
        ("by-clock", "ros2.mcap", format!("[tick]\nrate_hz = 50.0\n{STATES}[align]\nmax_staleness_ms = 15.0\n"), "[36, 60]"),
        // the same, skipping the stale tick instead
        ("drop", "ros2.mcap", format!("[tick]\nrate_hz = 50.0\n{STATES}[align]\nmax_staleness_ms = 15.0\non_stale = \"drop\"\n"), "[97]"),
        // a clock set back: a new episode where it goes back
        ("jump", "ros2_jump.mcap", format!("[tick]\ntopic = \"/cmd_vel\"\n{JOINTS}[align]\nmax_staleness_ms = 15.0\n"), "[5, 3]"),
        // Foxglove protobuf messages, decoded from the file's descriptors; a message of numbers
        // (pose.position: x, y, z) as a field
        // a status field that turns true at 1.0 s (tick 10: the episode's end, terminated) and
        // stays true until 1.4 s (ticks 11-13: no steps), and an episode marker at 2.05 s;
        // a terminated episode's length is written negative
        ("status", "status.mcap", format!("[tick]\ntopic = \"/cmd_vel\"\n{JOINTS}[termination]\ntopic = \"/task_status\"\nfield = \"data\"\n[align]\nmax_staleness_ms = 15.0\n[episodes]\nmarker = \"/episode_start\"\n"), "[-10, 6, 8]"),
        // joint states interpolated to each /cmd_vel message (5 ms after each 20 ms message:
        // w = 0.25), the command itself by its own last value
        ("linear-field", "ros2.mcap", "[tick]\ntopic = \"/cmd_vel\"\n[[obs]]\ntopic = \"/joint_states\"\nfield = \"position\"\nmethod = \"linear\"\n[[action]]\ntopic = \"/cmd_vel\"\nfield = \"linear.x\"\n[align]\nmax_staleness_ms = 15.0\n".to_string(), "[19]"),
        // a 40 Hz clock over /joint_states (50 Hz), every field interpolated: around the
        // dropped message (740 ms) the tick at 725 ms has its next message 35 ms later and the
        // one at 750 ms its last 30 ms before, both stale (ticks after the last message, at
        // 1980 ms, never come)
        ("linear-clock", "ros2.mcap", format!("[tick]\nrate_hz = 40.0\n{STATES}[align]\nmethod = \"linear\"\nmax_staleness_ms = 15.0\n"), "[28, 48]"),
        // a 5 Hz status (at 1 ms after each 200 ms, the last at 2801 ms) interpolated to the
        // 10 Hz /cmd_vel ticks: the ticks at 2805 and 2905 ms never get a later status
        ("linear-end", "status.mcap", "[tick]\ntopic = \"/cmd_vel\"\n[[obs]]\ntopic = \"/joint_states\"\nfield = \"position\"\n[[obs]]\ntopic = \"/task_status\"\nfield = \"data\"\n[[action]]\ntopic = \"/cmd_vel\"\nfield = \"linear.x\"\n[align]\nmethod = \"linear\"\nmax_staleness_ms = 200.0\n".to_string(), "[27]"),
        ("foxglove", "foxglove.mcap", "[tick]\ntopic = \"/target\"\n[[obs]]\ntopic = \"/tip\"\nfield = \"pose.position\"\n[[obs]]\ntopic = \"/tip\"\nfield = \"pose.orientation\"\n[[action]]\ntopic = \"/target\"\nfield = \"point\"\n[align]\nmax_staleness_ms = 60.0\n".to_string(), "[19]"),
    ] {
        let mapf = write_map(d, &format!("{name}.toml"), &map);
        let out = d.join(name);
        ok(&[&"convert", &fixture(&format!("robot/{rec}")), &"--map", &mapf, &"-o", &out, &"-q"]);
        let got = py(ALIGN_CHECK, &[&fixture(&format!("robot/{rec}")), &mapf, &out]);
        assert_eq!(got.trim(), want, "{name}: episode lengths");
    }
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(d.join("by-topic/manifest.json")).unwrap()).unwrap();
    assert_eq!((m["env"].as_str(), m["obs_dim"].as_u64(), m["action_dim"].as_u64(), m["sources"][0]["format"].as_str()), (Some("robot:fixture"), Some(4), Some(2), Some("mcap-recording")), "{m}");
    // JSON messages, a dotted path into an array element, the same rule
    let mapf = write_map(d, "json.toml", "[tick]\ntopic = \"/odom\"\n[[obs]]\ntopic = \"/odom\"\nfield = \"x\"\n[[obs]]\ntopic = \"/odom\"\nfield = \"theta\"\n[[action]]\ntopic = \"/odom\"\nfield = \"y\"\n");
    ok(&[&"convert", &fixture("robot/json.mcap"), &"--map", &mapf, &"-o", &d.join("json"), &"-q"]);
    let j: serde_json::Value = serde_json::from_slice(&ok(&[&"inspect", &d.join("json"), &"--json"]).stdout).unwrap();
    assert_eq!((j["episodes"].as_u64(), j["transitions"].as_u64()), (Some(1), Some(39)), "{j}");
}

/// A Foxglove JSON log's camera (foxglove.CompressedImage, its bytes a base64 string): every
/// step's frame is the JPEG of the last /camera message at or before its tick, as Python's
/// mcap reader and base64 give it.
#[test]
fn json_camera_frames_come_in_as_the_recorded_jpeg_bytes() {
    let dir = tmp();
    let d = dir.path();
    let mapf = write_map(d, "cam.toml", "[tick]\ntopic = \"/odom\"\n[[obs]]\ntopic = \"/odom\"\nfield = \"x\"\n[[obs]]\ntopic = \"/odom\"\nfield = \"theta\"\n[[action]]\ntopic = \"/odom\"\nfield = \"y\"\n[frames]\ntopic = \"/camera\"\n[align]\nmax_staleness_ms = 60.0\n");
    let out = d.join("cam");
    ok(&[&"convert", &fixture("robot/camera_json.mcap"), &"--map", &mapf, &"-o", &out, &"-q"]);
    let check = r#"
import sys, json, base64
sys.path.insert(0, 'tools')
from check_store import read_store
from mcap.reader import make_reader
rec, store = sys.argv[1:3]
manifest, _, eps = read_store(store)
assert manifest['frames'] == {'encoding': 'jpeg', 'source': '/camera.data'}, manifest['frames']
want, last = [], None
for schema, channel, message in make_reader(open(rec, 'rb')).iter_messages():
    if channel.topic == '/camera': last = base64.b64decode(json.loads(message.data)['data'])
    else: want.append(last)
assert len(eps) == 1 and eps[0]['frames'] == want[:-1], (len(eps), len(eps[0]['frames']), len(want))
print(len(eps[0]['frames']), len(set(want)))
"#;
    assert_eq!(py(check, &[&fixture("robot/camera_json.mcap"), &out]).trim(), "39 20");
}

#[test]
fn a_map_that_does_not_fit_the_recording_is_one_line_and_writes_nothing() {
    let dir = tmp();
    let d = dir.path();
    let tick = "[tick]\ntopic = \"/cmd_vel\"\n";
    for (name, map, want) in [
        ("topic", format!("{tick}[[obs]]\ntopic = \"/imu\"\nfield = \"x\"\n[[action]]\ntopic = \"/cmd_vel\"\nfield = \"linear.x\"\n"), "topic '/imu' is not in the recording"),
        ("field", format!("{tick}[[obs]]\ntopic = \"/joint_states\"\nfield = \"torque\"\n[[action]]\ntopic = \"/cmd_vel\"\nfield = \"linear.x\"\n"), "has no field 'torque'"),
        ("shape", format!("{tick}[[obs]]\ntopic = \"/joint_states\"\nfield = \"header.frame_id\"\n[[action]]\ntopic = \"/cmd_vel\"\nfield = \"linear.x\"\n"), "is not a number or an array of numbers"),
        ("no-tick", format!("{tick}{JOINTS}[align]\nmax_staleness_ms = 0.0\n"), "no tick has every mapped field"),
        ("toml", "[tick\n".to_string(), "not a topic map"),
        ("both", format!("[tick]\ntopic = \"/cmd_vel\"\nrate_hz = 5.0\n{JOINTS}"), "exactly one of topic or rate_hz"),
        ("marker", format!("{tick}{JOINTS}[episodes]\nmarker = \"/nope\"\n"), "marker topic '/nope' is not in the recording"),
        ("termination", format!("{tick}{JOINTS}[termination]\ntopic = \"/joint_states\"\nfield = \"position\"\n"), "is not one number or bool"),
        ("termination-method", format!("{tick}{JOINTS}[termination]\ntopic = \"/joint_states\"\nfield = \"position\"\nmethod = \"linear\"\n"), "[termination] takes no method"),
        ("method", format!("{tick}{JOINTS}[align]\nmethod = \"cubic\"\n"), "not a topic map"),
    ] {
        let mapf = write_map(d, &format!("{name}.toml"), &map);
        let out = d.join(format!("{name}-out"));
        let o = pbrl_data(&[&"convert", &fixture("robot/ros2.mcap"), &"--map", &mapf, &"-o", &out]);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{name}: {e}");
        assert!(e.trim().lines().count() == 1 && e.contains(want), "{name}: {e}");
        assert!(!out.exists(), "{name}: output written");
    }
    // camera frames that are not an encoded image
    for (name, field, want) in [("frames-string", "format", "is neither a JPEG nor a PNG image"), ("frames-message", "header", "is not a run of bytes"), ("frames-missing", "pixels", "has no field 'pixels'")] {
        let mapf = write_map(d, &format!("{name}.toml"), &format!("{tick}{JOINTS}[frames]\ntopic = \"/camera/image/compressed\"\nfield = \"{field}\"\n"));
        let out = d.join(format!("{name}-out"));
        let o = pbrl_data(&[&"convert", &fixture("robot/camera.mcap"), &"--map", &mapf, &"-o", &out]);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{name}: {e}");
        assert!(e.trim().lines().count() == 1 && e.contains(want) && e.contains("camera.mcap"), "{name}: {e}");
        assert!(!out.exists(), "{name}: output written");
    }
    // a recording without --map: said so
    let o = pbrl_data(&[&"convert", &fixture("robot/ros2.mcap"), &"-o", &d.join("plain")]);
    assert_eq!(o.status.code(), Some(1));
}
