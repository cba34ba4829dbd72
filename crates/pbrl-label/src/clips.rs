//! Segments rendered again from the simulator states their store recorded, or drawn from the
//! camera frames it recorded, ahead of the page.
//!
//! A clip is one PNG: the segment's frames stacked top to bottom (`width` × `height·L`), so
//! the page draws frame t of both sides from one image each, in step. Renders run on worker
//! threads, each with its own rendering bridge (`tools/sim_bridge.py` RENDER, MuJoCo on an
//! offscreen EGL context), fed by a queue: the page's prefetch of the next items asks for
//! their clips, so they are usually ready before the key press that shows them. A request for
//! a clip not yet rendered goes to the front of the queue and waits for it. A store with camera
//! frames (a robot recording's image topic, a LeRobot image feature) needs no simulator: its
//! JPEG or PNG frames are decoded and scaled (nearest pixel) to the clip's size.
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

/// What a clip is drawn from.
pub enum ClipSource {
    /// The segment's simulator states (L × state dim, back to back), rendered again.
    States(Vec<f32>),
    /// The segment's recorded camera frames (JPEG or PNG), one per step.
    Frames(Vec<Vec<u8>>),
}

struct Job {
    key: ClipKey,
    source: ClipSource,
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
    /// Starts `opts.workers` rendering threads; with a simulator (`sim`: the bridge and the
    /// environment) their bridges start with their first job of states (a bridge that cannot
    /// start fails its clips with the bridge's message).
    pub fn start(sim: Option<(BridgeLocation, String)>, opts: ClipOptions) -> Arc<Clips> {
        let clips = Arc::new(Clips { state: Mutex::new(State::default()), ready: Condvar::new(), opts });
        for _ in 0..clips.opts.workers.max(1) {
            let (c, sim) = (clips.clone(), sim.clone());
            std::thread::spawn(move || c.work(sim.as_ref()));
        }
        clips
    }

    /// Frame size.
    pub fn size(&self) -> (u32, u32) {
        (self.opts.width, self.opts.height)
    }

    fn work(&self, sim: Option<&(BridgeLocation, String)>) {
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
                let states = match &job.source {
                    ClipSource::Frames(images) => return recorded_sprite(images, self.opts.width, self.opts.height).map(Arc::new),
                    ClipSource::States(s) => s,
                };
                let Some((loc, env)) = sim else { return Err("this store's clips need a simulator, and none was started".into()) };
                if bridge.is_none() {
                    bridge = Some(Bridge::spawn_renderer(loc, env).map_err(|e| e.to_string())?);
                }
                let b = bridge.as_mut().expect("started above");
                let frames = b.render(self.opts.width, self.opts.height, &self.opts.camera, states).map_err(|e| {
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

    /// Queues a clip of the given source; `urgent` puts it first (and moves a queued clip to
    /// the front, whatever `source` is then).
    pub fn request(&self, key: ClipKey, source: ClipSource, urgent: bool) {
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
        let job = Job { key, source };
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

pub use pbrl_store::image::decode_rgb;

/// RGB rows of `sw` × `sh` scaled to `w` × `h` by the nearest source pixel.
pub fn scale_nearest(rgb: &[u8], sw: u32, sh: u32, w: u32, h: u32) -> Vec<u8> {
    let mut out = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h {
        let sy = ((u64::from(y) * 2 + 1) * u64::from(sh) / (u64::from(h) * 2)) as usize;
        for x in 0..w {
            let sx = ((u64::from(x) * 2 + 1) * u64::from(sw) / (u64::from(w) * 2)) as usize;
            let i = (sy * sw as usize + sx) * 3;
            out.extend_from_slice(&rgb[i..i + 3]);
        }
    }
    out
}

/// A clip of recorded frames: each decoded, scaled to `w` × `h`, stacked, as one PNG.
pub fn recorded_sprite(images: &[Vec<u8>], w: u32, h: u32) -> Result<Vec<u8>, String> {
    let mut rgb = Vec::with_capacity(images.len() * (w * h * 3) as usize);
    for (t, img) in images.iter().enumerate() {
        let (sw, sh, px) = decode_rgb(img).map_err(|e| format!("frame {t}: {e}"))?;
        rgb.extend(if (sw, sh) == (w, h) { px } else { scale_nearest(&px, sw, sh, w, h) });
    }
    sprite_png(&rgb, w, h * images.len() as u32)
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
