//! Segments rendered again from the simulator states their store recorded, ahead of the page.
//!
//! A clip is one PNG: the segment's frames stacked top to bottom (`width` × `height·L`), so
//! the page draws frame t of both sides from one image each, in step. Renders run on worker
//! threads, each with its own rendering bridge (`tools/sim_bridge.py` RENDER, MuJoCo on an
//! offscreen EGL context), fed by a queue: the page's prefetch of the next items asks for
//! their clips, so they are usually ready before the key press that shows them. A request for
//! a clip not yet rendered goes to the front of the queue and waits for it.
use pbrl_sim::bridge::{Bridge, BridgeLocation};
use std::collections::{HashMap, HashSet, VecDeque};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

/// Which clip: (item, side 0 = left, 1 = right).
pub type ClipKey = (usize, u8);

/// Clips kept in memory (a few MB each at the default size).
const CACHE: usize = 48;

/// How clips are drawn.
#[derive(Debug, Clone)]
pub struct ClipOptions {
    /// Frame width in pixels.
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// Camera name (empty: the environment's default view).
    pub camera: String,
    /// Rendering threads (one bridge each).
    pub workers: usize,
}

struct Job {
    key: ClipKey,
    states: Vec<f32>,
}

#[derive(Default)]
struct State {
    done: HashMap<ClipKey, Result<Arc<Vec<u8>>, String>>,
    order: VecDeque<ClipKey>,
    queue: VecDeque<Job>,
    pending: HashSet<ClipKey>,
}

/// The clip renderer and its cache.
pub struct Clips {
    state: Mutex<State>,
    ready: Condvar,
    opts: ClipOptions,
}

impl Clips {
    /// Starts `opts.workers` rendering threads for `env`; their bridges start with their first
    /// job (a bridge that cannot start fails its clips with the bridge's message).
    pub fn start(loc: BridgeLocation, env: String, opts: ClipOptions) -> Arc<Clips> {
        let clips = Arc::new(Clips { state: Mutex::new(State::default()), ready: Condvar::new(), opts });
        for _ in 0..clips.opts.workers.max(1) {
            let (c, loc, env) = (clips.clone(), loc.clone(), env.clone());
            std::thread::spawn(move || c.work(&loc, &env));
        }
        clips
    }

    /// Frame size.
    pub fn size(&self) -> (u32, u32) {
        (self.opts.width, self.opts.height)
    }

    fn work(&self, loc: &BridgeLocation, env: &str) {
        let mut bridge: Option<Bridge> = None;
        loop {
            let job = {
                let mut s = self.state.lock().unwrap_or_else(|e| e.into_inner());
                loop {
                    if let Some(j) = s.queue.pop_front() {
                        break j;
                    }
                    s = self.ready.wait(s).unwrap_or_else(|e| e.into_inner());
                }
            };
            let result = (|| -> Result<Arc<Vec<u8>>, String> {
                if bridge.is_none() {
                    bridge = Some(Bridge::spawn_renderer(loc, env).map_err(|e| e.to_string())?);
                }
                let b = bridge.as_mut().expect("started above");
                let frames = b.render(self.opts.width, self.opts.height, &self.opts.camera, &job.states).map_err(|e| {
                    e.to_string()
                });
                let frames = match frames {
                    Ok(f) => f,
                    Err(e) => {
                        bridge = None; // a fresh one for the next clip
                        return Err(e);
                    }
                };
                let rows = frames.len() / (3 * self.opts.width as usize);
                sprite_png(&frames, self.opts.width, rows as u32).map(Arc::new)
            })();
            let mut s = self.state.lock().unwrap_or_else(|e| e.into_inner());
            s.pending.remove(&job.key);
            s.done.insert(job.key, result);
            s.order.push_back(job.key);
            while s.order.len() > CACHE {
                if let Some(old) = s.order.pop_front() {
                    s.done.remove(&old);
                }
            }
            self.ready.notify_all();
        }
    }

    /// Whether the clip is rendered or on its way.
    pub fn known(&self, key: ClipKey) -> bool {
        let s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        s.done.contains_key(&key) || s.pending.contains(&key)
    }

    /// Queues a clip of the given states (L × state dim, back to back); `urgent` puts it first.
    pub fn request(&self, key: ClipKey, states: Vec<f32>, urgent: bool) {
        let mut s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        if s.done.contains_key(&key) {
            return;
        }
        if s.pending.contains(&key) {
            if urgent {
                if let Some(i) = s.queue.iter().position(|j| j.key == key) {
                    let j = s.queue.remove(i).expect("found");
                    s.queue.push_front(j);
                }
            }
            return;
        }
        s.pending.insert(key);
        let job = Job { key, states };
        if urgent {
            s.queue.push_front(job);
        } else {
            s.queue.push_back(job);
        }
        self.ready.notify_all();
    }

    /// The clip, waiting up to `timeout` for it; `None` if it is not rendered by then or was
    /// never asked for.
    pub fn wait(&self, key: ClipKey, timeout: Duration) -> Option<Result<Arc<Vec<u8>>, String>> {
        let deadline = std::time::Instant::now() + timeout;
        let mut s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if let Some(r) = s.done.get(&key) {
                return Some(r.clone());
            }
            if !s.pending.contains(&key) {
                return None;
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return None;
            }
            s = self.ready.wait_timeout(s, left).unwrap_or_else(|e| e.into_inner()).0;
        }
    }
}

/// RGB rows (`width` × `rows`) as a PNG.
pub fn sprite_png(rgb: &[u8], width: u32, rows: u32) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width, rows);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        let mut w = enc.write_header().map_err(|e| e.to_string())?;
        w.write_image_data(rgb).map_err(|e| e.to_string())?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sprite_png_round_trips_through_the_png_decoder() {
        let (w, h) = (5u32, 4u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
        let bytes = sprite_png(&rgb, w, h).unwrap();
        let dec = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height, info.color_type), (w, h, png::ColorType::Rgb));
        assert_eq!(&buf[..info.buffer_size()], &rgb[..]);
    }
}
