//! `actor rollout --video OUT.gif|OUT.mp4`: the episode rendered offscreen.
//!
//! Frames come from MuJoCo's own renderer (`mujoco_rs::renderer`) on a
//! headless EGL context: a GPU's where there is one, Mesa's software
//! rasteriser (llvmpipe) otherwise. No window and no X server are needed.
//!
//! The picture is gymnasium's `render_mode="rgb_array"` (`MujocoRenderer`
//! with its `OffScreenViewer`, gymnasium 1.4.0):
//! - 480 x 480 pixels (`mujoco_env.DEFAULT_SIZE`);
//! - a free camera whose `lookat` is the median of the geoms' positions and
//!   whose `distance` is the model's extent when the viewer is made (at the
//!   first frame), then overridden by the task's `DEFAULT_CAMERA_CONFIG`
//!   ([`gym_camera`]). Gymnasium leaves the camera free, so its
//!   `trackbodyid` has no effect there and a fast Hopper runs out of the
//!   picture; [`CameraMode::Track`] follows that body instead;
//! - one frame after the reset and one after each step (gymnasium's
//!   `RecordVideo`), so an episode of `n` steps gives `n + 1` frames;
//! - the frame rate is the env's, `1 / dt` (gymnasium's `render_fps`).
//!
//! A GIF has one palette (255 colours, NeuQuant on the first frame) and
//! stores each frame as its change from the previous one.
//!
//! GIF delays are whole hundredths of a second and players show a delay
//! under 2/100 s as 1/10 s, so a GIF frame lasts at least 20 ms: at
//! Hopper's 125 fps the GIF plays 2.5 times slower than real time unless
//! `--video-stride 3` keeps every third frame. The delays carry the
//! rounding over from frame to frame, so the GIF's total length is the
//! episode's to within 10 ms.
use std::fmt;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::num::NonZero;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::{MjRenderer, RendererError};

use maxent_env::{Env, TaskKind};

/// How the camera is placed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CameraMode {
    /// Gymnasium's: a free camera set once from `DEFAULT_CAMERA_CONFIG`.
    #[default]
    Gymnasium,
    /// Gymnasium's distance, elevation and azimuth, but tracking the task's
    /// `trackbodyid` (the torso; body 1 where the task names none).
    Track,
}

impl std::str::FromStr for CameraMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "gymnasium" => Ok(CameraMode::Gymnasium),
            "track" => Ok(CameraMode::Track),
            other => Err(format!("unknown camera {other:?}: expected gymnasium or track")),
        }
    }
}

/// Options of a recording.
#[derive(Debug, Clone)]
pub struct VideoConfig {
    /// Where to write it; `.gif`, or `.mp4` (needs `ffmpeg` on `PATH`).
    pub path: PathBuf,
    /// Frame width, pixels (gymnasium: 480).
    pub width: u32,
    /// Frame height, pixels (gymnasium: 480).
    pub height: u32,
    /// Keep every `stride`-th frame (1: every frame).
    pub stride: u32,
    /// Camera placement.
    pub camera: CameraMode,
}

impl VideoConfig {
    /// Gymnasium's size, every frame, gymnasium's camera.
    pub fn new(path: PathBuf) -> VideoConfig {
        VideoConfig { path, width: 480, height: 480, stride: 1, camera: CameraMode::Gymnasium }
    }
}

/// Why a video could not be made.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    /// No OpenGL context could be opened offscreen.
    #[error(
        "cannot start the offscreen renderer: {0}. maxent renders with EGL; on a machine without \
         a GPU it needs Mesa's software EGL (Debian: apt-get install libegl1 libegl-mesa0 \
         libgl1-mesa-dri; scripts/setup.sh installs them)"
    )]
    NoRenderer(String),
    /// Rendering a frame failed after the renderer started.
    #[error("rendering failed: {0}")]
    Render(String),
    /// The output's extension is neither .gif nor .mp4.
    #[error("cannot write video {0}: the file name must end in .gif or .mp4")]
    Format(PathBuf),
    /// `.mp4` was asked for and there is no ffmpeg.
    #[error("cannot write {0}: .mp4 needs ffmpeg on PATH ({1}); write a .gif instead")]
    NoFfmpeg(PathBuf, String),
    /// Width, height or stride out of range.
    #[error("{0}")]
    Size(String),
    /// Writing the file failed.
    #[error("writing {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// The GIF encoder refused a frame.
    #[error("encoding {path}: {msg}")]
    Encode { path: PathBuf, msg: String },
}

/// Gymnasium v5's `DEFAULT_CAMERA_CONFIG` of a task: the `MjvCamera`
/// fields it sets (`None`: left as the viewer made them).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GymCamera {
    pub trackbodyid: Option<i32>,
    pub distance: Option<f64>,
    pub lookat: Option<[f64; 3]>,
    pub elevation: Option<f64>,
}

/// The camera config each `*_v5.py` of gymnasium 1.4.0 passes to
/// `MujocoEnv` by default. Swimmer and InvertedDoublePendulum pass none
/// (InvertedDoublePendulum defines one but its default argument is `None`).
pub fn gym_camera(kind: TaskKind) -> GymCamera {
    let c = |trackbodyid, distance, lookat, elevation| GymCamera { trackbodyid, distance, lookat, elevation };
    match kind {
        TaskKind::Hopper | TaskKind::Walker2d => {
            let d = if kind == TaskKind::Hopper { 3.0 } else { 4.0 };
            c(Some(2), Some(d), Some([0.0, 0.0, 1.15]), Some(-20.0))
        }
        TaskKind::Humanoid => c(Some(1), Some(4.0), Some([0.0, 0.0, 2.0]), Some(-20.0)),
        TaskKind::HumanoidStandup => c(Some(1), Some(4.0), Some([0.0, 0.0, 0.8925]), Some(-20.0)),
        TaskKind::HalfCheetah | TaskKind::Ant => c(None, Some(4.0), None, None),
        TaskKind::InvertedPendulum => c(Some(0), Some(2.04), None, None),
        TaskKind::Pusher => c(Some(-1), Some(4.0), None, None),
        TaskKind::Reacher => c(Some(0), None, None, None),
        TaskKind::Swimmer | TaskKind::InvertedDoublePendulum => GymCamera::default(),
    }
}

/// numpy's `median` of one coordinate (the mean of the two middle values
/// for an even count).
fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

/// The camera gymnasium's viewer would use for `env` in its current state
/// (`OffScreenViewer._init_camera`, then `_set_cam_config`).
pub fn initial_camera(env: &Env, mode: CameraMode) -> MjvCamera {
    let mut cam = MjvCamera::default();
    cam.type_ = MjtCamera::mjCAMERA_FREE as i32;
    cam.fixedcamid = -1;
    let xpos = env.sim().data().geom_xpos();
    for (i, l) in cam.lookat.iter_mut().enumerate() {
        *l = median(xpos.iter().map(|p| p[i]).collect());
    }
    cam.distance = env.sim().model().stat().extent;
    let g = gym_camera(env.kind());
    if let Some(t) = g.trackbodyid {
        cam.trackbodyid = t;
    }
    if let Some(d) = g.distance {
        cam.distance = d;
    }
    if let Some(l) = g.lookat {
        cam.lookat = l;
    }
    if let Some(e) = g.elevation {
        cam.elevation = e;
    }
    if mode == CameraMode::Track {
        cam.type_ = MjtCamera::mjCAMERA_TRACKING as i32;
        if cam.trackbodyid < 1 {
            cam.trackbodyid = 1;
        }
    }
    cam
}

enum Sink {
    /// The encoder is made at the first frame, whose colours give the palette.
    Gif { file: Option<BufWriter<File>>, gif: Option<GifState>, delay: DelayClock },
    Ffmpeg { child: Child },
}

/// Index of the transparent colour: "same as the previous frame".
const UNCHANGED: u8 = 255;

/// One palette for the whole GIF (NeuQuant on the first frame, 255
/// colours), and each frame stored as its difference from the previous
/// one (unchanged pixels transparent), so a still background costs little.
struct GifState {
    encoder: gif::Encoder<BufWriter<File>>,
    quant: color_quant::NeuQuant,
    nearest: std::collections::HashMap<[u8; 3], u8>,
    previous: Vec<u8>,
}

impl GifState {
    fn new(file: BufWriter<File>, width: u16, height: u16, rgb: &[u8]) -> Result<GifState, gif::EncodingError> {
        let rgba: Vec<u8> = rgb.chunks_exact(3).flat_map(|p| [p[0], p[1], p[2], 255]).collect();
        let quant = color_quant::NeuQuant::new(10, 255, &rgba);
        let mut palette = quant.color_map_rgb();
        palette.resize(256 * 3, 0);
        let mut encoder = gif::Encoder::new(file, width, height, &palette)?;
        encoder.set_repeat(gif::Repeat::Infinite)?;
        Ok(GifState { encoder, quant, nearest: Default::default(), previous: Vec::new() })
    }

    fn frame(&mut self, width: u16, height: u16, rgb: &[u8], delay: u16) -> Result<(), gif::EncodingError> {
        let (quant, nearest) = (&self.quant, &mut self.nearest);
        let index: Vec<u8> = rgb
            .chunks_exact(3)
            .map(|p| *nearest.entry([p[0], p[1], p[2]]).or_insert_with(|| quant.index_of(&[p[0], p[1], p[2], 255]) as u8))
            .collect();
        let buffer: Vec<u8> = if self.previous.len() == index.len() {
            index.iter().zip(&self.previous).map(|(&i, &p)| if i == p { UNCHANGED } else { i }).collect()
        } else {
            index.clone()
        };
        let frame = gif::Frame {
            width,
            height,
            delay,
            dispose: gif::DisposalMethod::Keep,
            transparent: Some(UNCHANGED),
            buffer: std::borrow::Cow::Owned(buffer),
            ..gif::Frame::default()
        };
        self.encoder.write_frame(&frame)?;
        self.previous = index;
        Ok(())
    }
}

/// Turns a constant frame period into GIF delays (hundredths of a second,
/// at least 2) that keep the running total on the true clock.
#[derive(Debug, Clone)]
pub struct DelayClock {
    period_cs: f64,
    frames: u64,
    shown_cs: u64,
}

impl DelayClock {
    /// A clock for frames `period_s` seconds apart.
    pub fn new(period_s: f64) -> DelayClock {
        DelayClock { period_cs: period_s * 100.0, frames: 0, shown_cs: 0 }
    }
    /// The delay of the next frame.
    pub fn next_delay(&mut self) -> u16 {
        self.frames += 1;
        let due = (self.frames as f64 * self.period_cs).round() as u64;
        let d = due.saturating_sub(self.shown_cs).max(2);
        self.shown_cs += d;
        d.min(u16::MAX as u64) as u16
    }
}

/// Renders an env's frames into a GIF or an MP4.
pub struct VideoWriter {
    cfg: VideoConfig,
    renderer: MjRenderer,
    sink: Option<Sink>,
    frames_seen: u64,
    frames_written: u64,
}

impl fmt::Debug for VideoWriter {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("VideoWriter").field("cfg", &self.cfg).field("frames_written", &self.frames_written).finish()
    }
}

fn renderer_error(e: RendererError) -> String {
    match e {
        RendererError::GlutinError(g) => g.to_string(),
        other => {
            let mut s = other.to_string();
            let mut src = std::error::Error::source(&other);
            while let Some(c) = src {
                s.push_str(&format!(": {c}"));
                src = c.source();
            }
            s
        }
    }
}

impl VideoWriter {
    /// Opens the renderer for `env`'s model and the output file. Fails
    /// with a clear [`VideoError`] (never a crash) where no offscreen
    /// context can be made, the format is unknown or ffmpeg is missing.
    pub fn new(env: &Env, cfg: VideoConfig) -> Result<VideoWriter, VideoError> {
        let ext = cfg.path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        let mp4 = match ext.as_deref() {
            Some("gif") => false,
            Some("mp4") => true,
            _ => return Err(VideoError::Format(cfg.path.clone())),
        };
        if cfg.stride == 0 {
            return Err(VideoError::Size("--video-stride must be at least 1".into()));
        }
        let global = &env.sim().model().vis().global;
        let (offw, offh) = (global.offwidth.max(0) as u32, global.offheight.max(0) as u32);
        if cfg.width == 0 || cfg.height == 0 || cfg.width > offw || cfg.height > offh {
            return Err(VideoError::Size(format!(
                "video size {}x{} must be between 1x1 and the model's offscreen buffer, {offw}x{offh} \
                 (<visual><global offwidth offheight> in its XML)",
                cfg.width, cfg.height
            )));
        }
        if !mp4 && (cfg.width > u16::MAX as u32 || cfg.height > u16::MAX as u32) {
            return Err(VideoError::Size("a GIF is at most 65535 pixels wide and high".into()));
        }
        if mp4 && cfg.width % 2 + cfg.height % 2 != 0 {
            return Err(VideoError::Size(format!("an .mp4 needs an even width and height, not {}x{}", cfg.width, cfg.height)));
        }
        let fps = 1.0 / (env.sim().dt() * cfg.stride as f64);
        if mp4 {
            if let Err(e) = Command::new("ffmpeg").arg("-version").stdout(Stdio::null()).stderr(Stdio::null()).status() {
                return Err(VideoError::NoFfmpeg(cfg.path.clone(), e.to_string()));
            }
        }
        let (w, h) = (
            NonZero::new(cfg.width).ok_or_else(|| VideoError::Size("zero width".into()))?,
            NonZero::new(cfg.height).ok_or_else(|| VideoError::Size("zero height".into()))?,
        );
        let renderer = MjRenderer::builder()
            .width(w.get())
            .height(h.get())
            .camera(initial_camera(env, cfg.camera))
            .build(env.sim().model())
            .map_err(|e| VideoError::NoRenderer(renderer_error(e)))?;
        let io = |source| VideoError::Io { path: cfg.path.clone(), source };
        let sink = if mp4 {
            let child = Command::new("ffmpeg")
                .args(["-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s"])
                .arg(format!("{}x{}", cfg.width, cfg.height))
                .arg("-framerate")
                .arg(format!("{fps}"))
                .args(["-i", "-", "-pix_fmt", "yuv420p"])
                .arg(&cfg.path)
                .stdin(Stdio::piped())
                .spawn()
                .map_err(|e| VideoError::NoFfmpeg(cfg.path.clone(), e.to_string()))?;
            Sink::Ffmpeg { child }
        } else {
            let file = BufWriter::new(File::create(&cfg.path).map_err(io)?);
            Sink::Gif { file: Some(file), gif: None, delay: DelayClock::new(1.0 / fps) }
        };
        Ok(VideoWriter { cfg, renderer, sink: Some(sink), frames_seen: 0, frames_written: 0 })
    }

    /// Renders `env`'s current state as the next frame (kept if it falls
    /// on the stride).
    pub fn capture(&mut self, env: &mut Env) -> Result<(), VideoError> {
        let keep = self.frames_seen % self.cfg.stride as u64 == 0;
        self.frames_seen += 1;
        if !keep {
            return Ok(());
        }
        self.renderer.sync_data(env.sim_mut().data_mut()).map_err(|e| VideoError::Render(renderer_error(e)))?;
        self.renderer.render().map_err(|e| VideoError::Render(renderer_error(e)))?;
        let rgb = self.renderer.rgb_flat().ok_or_else(|| VideoError::Render("no RGB buffer".into()))?;
        let path = self.cfg.path.clone();
        match self.sink.as_mut() {
            Some(Sink::Gif { file, gif, delay }) => {
                let (w, h) = (self.cfg.width as u16, self.cfg.height as u16);
                let enc = |e: gif::EncodingError| VideoError::Encode { path: path.clone(), msg: e.to_string() };
                if gif.is_none() {
                    let f = file.take().ok_or_else(|| VideoError::Render("the GIF file is gone".into()))?;
                    *gif = Some(GifState::new(f, w, h, rgb).map_err(enc)?);
                }
                if let Some(g) = gif.as_mut() {
                    g.frame(w, h, rgb, delay.next_delay()).map_err(enc)?;
                }
            }
            Some(Sink::Ffmpeg { child }) => {
                let stdin = child.stdin.as_mut().ok_or_else(|| VideoError::Render("ffmpeg has no stdin".into()))?;
                stdin.write_all(rgb).map_err(|source| VideoError::Io { path, source })?;
            }
            None => return Err(VideoError::Render("the video is already finished".into())),
        }
        self.frames_written += 1;
        Ok(())
    }

    /// Frames written so far.
    pub fn frames_written(&self) -> u64 {
        self.frames_written
    }

    /// Flushes and closes the file; returns the number of frames written.
    pub fn finish(mut self) -> Result<u64, VideoError> {
        let path = self.cfg.path.clone();
        match self.sink.take() {
            Some(Sink::Gif { gif: Some(g), .. }) => {
                let mut file = g.encoder.into_inner().map_err(|source| VideoError::Io { path: path.clone(), source })?;
                file.flush().map_err(|source| VideoError::Io { path, source })?;
            }
            Some(Sink::Gif { gif: None, .. }) => {
                // No frame was rendered: no GIF (an empty file would not decode).
                let _ = std::fs::remove_file(&path);
                return Err(VideoError::Render("no frame was rendered".into()));
            }
            Some(Sink::Ffmpeg { mut child }) => {
                drop(child.stdin.take());
                let status = child.wait().map_err(|source| VideoError::Io { path: path.clone(), source })?;
                if !status.success() {
                    return Err(VideoError::Encode { path, msg: format!("ffmpeg exited with {status}") });
                }
            }
            None => {}
        }
        Ok(self.frames_written)
    }

    /// The output path.
    pub fn path(&self) -> &Path {
        &self.cfg.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delays_keep_the_true_clock() {
        // Hopper: 8 ms frames. Every delay is at least 2 cs, and the total
        // never runs more than 1 cs ahead of the clamped ideal.
        let mut c = DelayClock::new(0.008);
        let total: u64 = (0..1000).map(|_| c.next_delay() as u64).sum();
        assert_eq!(total, 2000, "1000 frames of >= 20 ms");
        // Hopper with stride 3: 24 ms frames, 24 s per 1000 frames.
        let mut c = DelayClock::new(0.024);
        let d: Vec<u16> = (0..1000).map(|_| c.next_delay()).collect();
        assert!(d.iter().all(|&x| x == 2 || x == 3), "{:?}", &d[..10]);
        assert_eq!(d.iter().map(|&x| x as u64).sum::<u64>(), 2400);
        // InvertedPendulum: 40 ms, exact.
        let mut c = DelayClock::new(0.04);
        assert!((0..100).all(|_| c.next_delay() == 4));
    }

    #[test]
    fn median_is_numpys() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
    }

    #[test]
    fn camera_configs_are_gymnasiums() {
        let h = gym_camera(TaskKind::Hopper);
        assert_eq!((h.trackbodyid, h.distance, h.lookat, h.elevation), (Some(2), Some(3.0), Some([0.0, 0.0, 1.15]), Some(-20.0)));
        assert_eq!(gym_camera(TaskKind::Swimmer), GymCamera::default());
        assert_eq!(gym_camera(TaskKind::InvertedPendulum).distance, Some(2.04));
    }
}
