//! Frame jobs: tracing on a rayon pool while the event loop stays free.
//!
//! At most one frame is in flight. [`Tracer::submit`] moves the frame,
//! accumulation and upload buffers into a job on the pool; the job traces
//! (inside `catch_unwind`), accumulates, converts to the Rgba16Float bytes
//! the present pass reads, sends everything back through a channel and wakes
//! the event loop. The event loop picks the result up with [`Tracer::poll`]
//! on its next turn, so it never waits on a frame.
//!
//! A job in flight can be cancelled ([`Tracer::cancel`]): the renderer checks
//! the job's flag before every tile, and a cancelled job neither accumulates
//! nor uploads, so the window keeps showing the last complete frame.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;
use std::time::Instant;

use glam::Vec3;
use half::slice::{HalfBitsSliceExt, HalfFloatSliceExt};

use raypack::panic::panic_message;
use raypack::render::{render_cancellable, Frame, RenderSettings, RenderStats, World};
use raypack::scene::Camera;

/// Everything that decides a frame's image except the AA jitter: frames with
/// equal keys are samples of the same picture and may be averaged.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewKey {
    pub world_id: u64,
    pub camera: Camera,
    /// With `jitter` zeroed.
    pub settings: RenderSettings,
}

/// One frame to trace.
pub struct Job {
    pub world: Arc<World>,
    pub key: ViewKey,
    /// Sub-pixel offset of this sample.
    pub jitter: [f32; 2],
    /// Add to the running average if the key matches (false: start over).
    pub accumulate: bool,
    /// Traced at the adaptive scale while the view moves.
    pub moving: bool,
    /// The earliest input this frame is the first to show (for the latency).
    pub input_at: Option<Instant>,
}

/// A finished job.
pub struct Done {
    pub key: ViewKey,
    pub stats: RenderStats,
    /// Samples now averaged in `upload` (0 after a panic).
    pub samples: u32,
    /// `Err(panic message)` when tracing panicked; the upload is then stale.
    pub outcome: Result<(), String>,
    pub width: u32,
    pub height: u32,
    /// Given up before it was complete: nothing was uploaded.
    pub cancelled: bool,
    pub moving: bool,
    pub input_at: Option<Instant>,
}

/// The job in flight, as the event loop sees it.
pub struct InFlight {
    pub key: ViewKey,
    pub started: Instant,
    pub moving: bool,
    cancel: Arc<AtomicBool>,
}

/// Buffers that travel with the job and come back, so no frame allocates.
#[derive(Default)]
struct Buffers {
    frame: Frame,
    /// Sum of the linear samples of `sum_key`.
    sum: Vec<Vec3>,
    sum_key: Option<ViewKey>,
    samples: u32,
    /// The average as Rgba16Float bits, row-major, ready for pixels' buffer.
    upload: Vec<u16>,
}

struct Message {
    done: Done,
    buffers: Buffers,
}

/// The render pool and the job in flight.
pub struct Tracer {
    pool: rayon::ThreadPool,
    threads: usize,
    tx: Sender<Message>,
    rx: Receiver<Message>,
    wake: Arc<dyn Fn() + Send + Sync>,
    /// `None` while a job has them.
    buffers: Option<Buffers>,
    in_flight: Option<InFlight>,
}

impl Tracer {
    /// A tracer on a pool of `threads` threads (0 = one per core); `wake` is
    /// called from the pool when a frame is done.
    pub fn new(threads: usize, wake: Arc<dyn Fn() + Send + Sync>) -> Result<Tracer, String> {
        let pool = build_pool(threads)?;
        let (tx, rx) = channel();
        Ok(Tracer {
            threads: pool.current_num_threads(),
            pool,
            tx,
            rx,
            wake,
            buffers: Some(Buffers::default()),
            in_flight: None,
        })
    }

    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Runs `f` on the render pool (blocking), e.g. to update the world
    /// between frames with all threads.
    pub fn install<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        self.pool.install(f)
    }

    /// Replaces the pool (a job still running finishes on the old one).
    pub fn set_threads(&mut self, threads: usize) -> Result<(), String> {
        let pool = build_pool(threads)?;
        self.threads = pool.current_num_threads();
        self.pool = pool;
        Ok(())
    }

    pub fn busy(&self) -> bool {
        self.buffers.is_none()
    }

    /// The job in flight, if any.
    pub fn in_flight(&self) -> Option<&InFlight> {
        self.in_flight.as_ref()
    }

    /// Asks the job in flight to stop; it comes back from `poll` with
    /// `cancelled` set (unless it had already finished).
    pub fn cancel(&self) {
        if let Some(f) = &self.in_flight {
            f.cancel.store(true, Ordering::Relaxed);
        }
    }

    /// Starts `job`; returns false (and does nothing) while another is in flight.
    pub fn submit(&mut self, job: Job) -> bool {
        let Some(mut buffers) = self.buffers.take() else { return false };
        let tx = self.tx.clone();
        let wake = self.wake.clone();
        let cancel = Arc::new(AtomicBool::new(false));
        self.in_flight = Some(InFlight {
            key: job.key.clone(),
            started: Instant::now(),
            moving: job.moving,
            cancel: cancel.clone(),
        });
        self.pool.spawn(move || {
            let Job { world, key, jitter, accumulate, moving, input_at } = job;
            let mut settings = key.settings.clone();
            settings.jitter = jitter;
            let (w, h) = (settings.width, settings.height);
            let traced = catch_unwind(AssertUnwindSafe(|| {
                buffers.frame.resize(w, h);
                render_cancellable(&world, &key.camera, &settings, &mut buffers.frame, &cancel)
            }));
            let (stats, outcome) = match traced {
                Ok(stats) => {
                    // A torn frame is never accumulated or uploaded.
                    if !stats.cancelled {
                        buffers.add_sample(&key, accumulate);
                        buffers.write_upload();
                    }
                    (stats, Ok(()))
                }
                Err(panic) => (RenderStats::default(), Err(panic_message(panic.as_ref()))),
            };
            let cancelled = stats.cancelled;
            // Let go of the world before reporting, so the window can take it
            // back exclusively (to change lights) as soon as it has the result.
            drop(world);
            let samples = if outcome.is_ok() && !cancelled { buffers.samples } else { 0 };
            let done = Done { key, stats, samples, outcome, width: w, height: h, cancelled, moving, input_at };
            // The receiver only goes away when the app shuts down.
            let _ = tx.send(Message { done, buffers });
            wake();
        });
        true
    }

    /// The finished frame, if any. `upload` receives its pixels (Rgba16Float
    /// bytes, `8 * width * height`) unless the job panicked or was cancelled.
    pub fn poll(&mut self, upload: impl FnOnce(&Done, &[u8])) -> Option<Done> {
        let Message { done, buffers } = self.rx.try_recv().ok()?;
        self.in_flight = None;
        if done.outcome.is_ok() && !done.cancelled {
            upload(&done, bytemuck::cast_slice(&buffers.upload));
        }
        self.buffers = Some(buffers);
        Some(done)
    }
}

impl Buffers {
    /// Adds `frame` to the running sum, or restarts it with `frame`.
    fn add_sample(&mut self, key: &ViewKey, accumulate: bool) {
        let same = accumulate && self.sum_key.as_ref() == Some(key) && self.sum.len() == self.frame.pixels.len();
        if same {
            for (s, p) in self.sum.iter_mut().zip(&self.frame.pixels) {
                *s += *p;
            }
            self.samples += 1;
        } else {
            // The frame buffer is fully overwritten by the next render, so swap instead of copying.
            std::mem::swap(&mut self.sum, &mut self.frame.pixels);
            self.frame.pixels.resize(self.sum.len(), Vec3::ZERO);
            self.sum_key = Some(key.clone());
            self.samples = 1;
        }
    }

    /// Writes the average of the sum as Rgba16Float (alpha 1), with values
    /// clamped to what f16 holds and NaN mapped to 0.
    fn write_upload(&mut self) {
        const CHUNK: usize = 64;
        let inv = 1.0 / self.samples.max(1) as f32;
        self.upload.resize(self.sum.len() * 4, 0);
        let mut tmp = [0f32; CHUNK * 4];
        for (src, dst) in self.sum.chunks(CHUNK).zip(self.upload.chunks_mut(CHUNK * 4)) {
            for (p, t) in src.iter().zip(tmp.chunks_exact_mut(4)) {
                let c = *p * inv;
                t[0] = to_f16_range(c.x);
                t[1] = to_f16_range(c.y);
                t[2] = to_f16_range(c.z);
                t[3] = 1.0;
            }
            let n = dst.len();
            dst.reinterpret_cast_mut::<half::f16>().convert_from_f32_slice(&tmp[..n]);
        }
    }
}

/// Clamps to [0, f16::MAX]; NaN becomes 0.
#[inline]
fn to_f16_range(v: f32) -> f32 {
    if v > 0.0 {
        v.min(65504.0)
    } else {
        0.0
    }
}

fn build_pool(threads: usize) -> Result<rayon::ThreadPool, String> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("raypack-render-{i}"))
        .build()
        .map_err(|e| format!("cannot start {threads} render threads: {e}"))
}

/// The `i`-th sub-pixel offset of a (2, 3) Halton sequence, in [-0.5, 0.5);
/// sample 0 is the pixel centre so the first frame equals an un-jittered one.
pub fn jitter(i: u32) -> [f32; 2] {
    if i == 0 {
        return [0.0, 0.0];
    }
    [halton(i, 2) - 0.5, halton(i, 3) - 0.5]
}

fn halton(mut i: u32, base: u32) -> f32 {
    let (mut f, mut r) = (1.0f32, 0.0f32);
    while i > 0 {
        f /= base as f32;
        r += f * (i % base) as f32;
        i /= base;
    }
    r
}

/// Holds a target frame time by adjusting the resolution scale.
///
/// Cost is proportional to the traced pixels, i.e. to scale², so the scale
/// moves by the square root of the time ratio, half-way per frame, and only
/// when the frame time is more than 15% off target. Scales are quantised to
/// 1/32 so the buffer is not resized for tiny corrections.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AutoScale {
    pub scale: f32,
}

impl AutoScale {
    pub fn update(&mut self, frame_ms: f32, target_ms: f32, min: f32, max: f32) -> f32 {
        if frame_ms > 0.0 && target_ms > 0.0 && ((frame_ms - target_ms) / target_ms).abs() > 0.15 {
            let ideal = self.scale * (target_ms / frame_ms).sqrt();
            let next = self.scale + 0.5 * (ideal - self.scale);
            self.scale = (next * 32.0).round() / 32.0;
        }
        self.scale = self.scale.clamp(min, max);
        self.scale
    }

    /// Jumps straight to the scale that a frame of `frame_ms` traced at
    /// `frame_scale` predicts for the target (cost ~ scale²): used when a
    /// still view starts to move (its last frame was at full scale) and when
    /// a moving frame is given up as late (`frame_ms` is then a lower bound).
    pub fn jump(&mut self, frame_ms: f32, frame_scale: f32, target_ms: f32, min: f32, max: f32) -> f32 {
        if frame_ms > 0.0 && target_ms > 0.0 && frame_scale > 0.0 {
            let ideal = frame_scale * (target_ms / frame_ms).sqrt();
            self.scale = (ideal.min(self.scale) * 32.0).floor() / 32.0;
        }
        self.scale = self.scale.clamp(min, max);
        self.scale
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(world_id: u64) -> ViewKey {
        let camera = Camera::look_at("c", Vec3::Z, Vec3::ZERO, Vec3::Y, 1.0);
        ViewKey { world_id, camera, settings: RenderSettings { width: 2, height: 1, ..Default::default() } }
    }

    fn buffers_with(frame: [f32; 2]) -> Buffers {
        let pixels = frame.iter().map(|&v| Vec3::splat(v)).collect();
        Buffers { frame: Frame { width: 2, height: 1, pixels }, ..Default::default() }
    }

    fn sample(b: &mut Buffers, values: [f32; 2]) {
        b.frame.pixels = values.iter().map(|&v| Vec3::splat(v)).collect();
    }

    fn decoded(b: &Buffers) -> Vec<f32> {
        b.upload.reinterpret_cast::<half::f16>().iter().map(|h| h.to_f32()).collect()
    }

    #[test]
    fn accumulation_averages_samples_of_the_same_view() {
        let mut b = buffers_with([1.0, 0.0]);
        b.add_sample(&key(1), true);
        sample(&mut b, [3.0, 2.0]);
        b.add_sample(&key(1), true);
        assert_eq!(b.samples, 2);
        b.write_upload();
        assert_eq!(decoded(&b), vec![2.0, 2.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn a_new_view_or_disabled_accumulation_restarts() {
        let mut b = buffers_with([1.0, 1.0]);
        b.add_sample(&key(1), true);
        sample(&mut b, [5.0, 5.0]);
        b.add_sample(&key(2), true);
        assert_eq!(b.samples, 1);
        sample(&mut b, [7.0, 7.0]);
        b.add_sample(&key(2), false);
        assert_eq!(b.samples, 1);
        b.write_upload();
        assert_eq!(decoded(&b)[0], 7.0);
        // The frame buffer keeps its size for the next render.
        assert_eq!(b.frame.pixels.len(), 2);
    }

    #[test]
    fn upload_clamps_what_f16_cannot_hold() {
        let mut b = buffers_with([f32::NAN, 1e9]);
        b.add_sample(&key(1), true);
        b.write_upload();
        let d = decoded(&b);
        assert_eq!(d[0], 0.0);
        assert_eq!(d[4], 65504.0);
        assert!(d.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn jitter_starts_centred_and_stays_in_the_pixel() {
        assert_eq!(jitter(0), [0.0, 0.0]);
        let mut seen = Vec::new();
        for i in 1..64 {
            let j = jitter(i);
            assert!(j.iter().all(|v| (-0.5..0.5).contains(v)), "{j:?}");
            assert!(!seen.contains(&j));
            seen.push(j);
        }
        assert_eq!(jitter(1), [0.0, -0.5 + 1.0 / 3.0]);
    }

    #[test]
    fn auto_scale_holds_the_target() {
        let mut a = AutoScale { scale: 1.0 };
        // Four times too slow: the scale drops towards 0.5 (cost ~ scale^2).
        let s1 = a.update(132.0, 33.0, 0.25, 1.0);
        assert!((0.5..1.0).contains(&s1), "{s1}");
        for _ in 0..20 {
            let ms = 132.0 * a.scale * a.scale;
            a.update(ms, 33.0, 0.25, 1.0);
        }
        assert!((a.scale - 0.5).abs() <= 1.0 / 16.0, "{}", a.scale);
        // On target: unchanged.
        let before = a.scale;
        assert_eq!(a.update(35.0, 33.0, 0.25, 1.0), before);
        // Fast frames climb back to the maximum, never above.
        for _ in 0..20 {
            a.update(1.0, 33.0, 0.25, 0.75);
        }
        assert_eq!(a.scale, 0.75);
        // A slow still frame predicts the moving scale at once (never above the current one).
        let mut b = AutoScale { scale: 1.0 };
        assert_eq!(b.jump(33.0 * 16.0, 1.0, 33.0, 0.1, 1.0), 0.25);
        assert_eq!(b.jump(10.0, 1.0, 33.0, 0.1, 1.0), 0.25, "fast frames do not raise it");
        assert_eq!(b.jump(1e6, 1.0, 33.0, 0.2, 1.0), 0.2);
        // Very slow frames stop at the minimum.
        for _ in 0..20 {
            a.update(10_000.0, 33.0, 0.25, 1.0);
        }
        assert_eq!(a.scale, 0.25);
    }

    fn small_world() -> Arc<World> {
        Arc::new(World::new(raypack::scene::procedural::default_scene(), &raypack::accel::BuildSettings::default()))
    }

    fn job(world: &Arc<World>, world_id: u64, jitter: [f32; 2], accumulate: bool) -> Job {
        let camera = world.scene.cameras[0].clone();
        let settings = RenderSettings { width: 32, height: 18, ..Default::default() };
        Job {
            world: world.clone(),
            key: ViewKey { world_id, camera, settings },
            jitter,
            accumulate,
            moving: false,
            input_at: None,
        }
    }

    /// Waits for the job in flight; returns it and the uploaded bytes.
    fn finish(tracer: &mut Tracer) -> (Done, Option<Vec<u8>>) {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
        loop {
            let mut bytes = None;
            if let Some(done) = tracer.poll(|_, b| bytes = Some(b.to_vec())) {
                return (done, bytes);
            }
            assert!(std::time::Instant::now() < deadline, "the job never finished");
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
    }

    #[test]
    fn frames_come_back_through_the_channel_and_accumulate() {
        let woken = Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let w = woken.clone();
        let mut tracer =
            Tracer::new(2, Arc::new(move || _ = w.fetch_add(1, std::sync::atomic::Ordering::SeqCst))).unwrap();
        let world = small_world();
        assert!(tracer.submit(job(&world, 1, [0.0, 0.0], false)));
        assert!(tracer.busy());
        assert!(!tracer.submit(job(&world, 1, [0.0, 0.0], false)), "one job at a time");
        let (done, bytes) = finish(&mut tracer);
        assert!(done.outcome.is_ok());
        assert_eq!((done.width, done.height, done.samples), (32, 18, 1));
        assert_eq!(bytes.unwrap().len(), 32 * 18 * 8);
        assert!(done.stats.rays[0] > 0);
        assert!(!tracer.busy());
        assert!(woken.load(std::sync::atomic::Ordering::SeqCst) >= 1);
        // A second sample of the same view accumulates.
        assert!(tracer.submit(job(&world, 1, jitter(1), true)));
        assert_eq!(finish(&mut tracer).0.samples, 2);
        // Another view starts over.
        assert!(tracer.submit(job(&world, 2, [0.0, 0.0], true)));
        assert_eq!(finish(&mut tracer).0.samples, 1);
        // A rebuilt pool keeps working.
        tracer.set_threads(1).unwrap();
        assert_eq!(tracer.threads(), 1);
        assert!(tracer.submit(job(&world, 2, jitter(1), true)));
        assert_eq!(finish(&mut tracer).0.samples, 2);
    }

    #[test]
    fn a_cancelled_frame_is_never_presented_and_the_last_complete_one_stays() {
        let mut tracer = Tracer::new(2, Arc::new(|| {})).unwrap();
        let world = small_world();
        assert!(tracer.submit(job(&world, 1, [0.0, 0.0], false)));
        let (_, first) = finish(&mut tracer);
        let first = first.expect("a complete frame uploads");
        // A big frame of another view, cancelled as soon as it starts: it
        // stops within a tile, uploads nothing, and does not accumulate.
        let mut big = job(&world, 2, [0.0, 0.0], true);
        big.key.settings.width = 1920;
        big.key.settings.height = 1080;
        assert!(tracer.submit(big));
        assert_eq!(tracer.in_flight().map(|f| f.key.world_id), Some(2));
        tracer.cancel();
        let (done, bytes) = finish(&mut tracer);
        assert!(done.cancelled && done.stats.cancelled);
        assert!(bytes.is_none(), "a cancelled frame must not reach the screen");
        assert_eq!(done.samples, 0);
        assert!(done.stats.rays[0] < 1920 * 1080, "it stopped early: {} primary rays", done.stats.rays[0]);
        assert!(tracer.in_flight().is_none());
        // The running average still holds the first view: a new sample of it accumulates onto it.
        assert!(tracer.submit(job(&world, 1, jitter(1), true)));
        let (done, bytes) = finish(&mut tracer);
        assert_eq!(done.samples, 2);
        assert_eq!(bytes.map(|b| b.len()), Some(first.len()));
    }

    #[test]
    fn render_cancellable_stops_at_a_tile_boundary() {
        let world = small_world();
        let camera = world.scene.cameras[0].clone();
        let settings = RenderSettings { width: 64, height: 32, ..Default::default() };
        let mut f = Frame::new(64, 32);
        let stats = render_cancellable(&world, &camera, &settings, &mut f, &AtomicBool::new(true));
        assert!(stats.cancelled);
        assert_eq!(stats.total_rays(), 0);
        assert!(f.pixels.iter().all(|p| *p == Vec3::ZERO));
        let stats = render_cancellable(&world, &camera, &settings, &mut f, &AtomicBool::new(false));
        assert!(!stats.cancelled && stats.rays[0] == 64 * 32);
    }

    #[test]
    fn a_panicking_render_is_caught_and_the_tracer_survives() {
        let mut tracer = Tracer::new(1, Arc::new(|| {})).unwrap();
        let good = small_world();
        assert!(tracer.submit(job(&good, 1, [0.0, 0.0], false)));
        let (_, first) = finish(&mut tracer);
        // A world whose meshes vanished after the build: the renderer indexes out of bounds.
        let mut broken =
            World::new(raypack::scene::procedural::default_scene(), &raypack::accel::BuildSettings::default());
        broken.scene.meshes.clear();
        let broken = Arc::new(broken);
        assert!(tracer.submit(job(&broken, 2, [0.0, 0.0], false)));
        let (done, bytes) = finish(&mut tracer);
        assert!(done.outcome.is_err(), "the panic must be reported");
        assert!(bytes.is_none(), "a failed frame uploads nothing, so the last good frame stays");
        assert_eq!(done.samples, 0);
        // The job released the world, and the tracer takes new work.
        assert_eq!(Arc::strong_count(&broken), 1);
        assert!(tracer.submit(job(&good, 1, [0.0, 0.0], false)));
        let (done, again) = finish(&mut tracer);
        assert!(done.outcome.is_ok());
        assert_eq!(again, first, "the renderer is deterministic");
    }
}
