//! `--rerun FILE.rrd`: every step of a run, recorded for the rerun viewer (rerun.io), through
//! the rerun SDK (`re_sdk`, the SDK part of the `rerun` crate without its viewer, server and
//! catalog client: the same recordings, 76 crates and a C TLS library fewer to build).
//!
//! The loop that runs the episodes hands each moment to a [`Recorder::sink`] as an owned copy
//! ([`Moment`]) over a channel, and returns: a thread of the recorder's own turns it into
//! rerun's archetypes and logs them, and the SDK's file sink batches and writes on threads of
//! its own. A cell's control loop thus never waits on the encoding or on the disk. What is
//! logged, per step (timelines `step`, over the whole recording, `episode` and
//! `episode_step`):
//! - `camera/crop`, the 100x100 crop the agent saw, and `camera/frame` with the crop's corners
//!   (`camera/frame/roi`), when the cell can give its whole frame;
//! - `world/tcp`, the TCP in the estimated hole frame (what the agent observes), and
//!   `world/estimate`, the hole estimate at its origin;
//! - on the simulator, `world/truth`: the true hole, the plate, the peg and the contact points
//!   (radius growing with the normal force, labelled in newtons), all named simulator truth;
//! - `wrench/Fx` ... `wrench/Mz` (N, N m) with table 2's thresholds as lines
//!   (`wrench/Fz/warning`, `wrench/Fz/dangerous`, both signs);
//! - `agent/action` (its index), `agent/q_values` (the 33 Q-values, for an agent),
//!   `agent/reward`, `agent/tcs_level` (0 safe, 1 warning, 2 dangerous), and `log`, a line a
//!   step and one at each episode's start (its seed, AASM's wrist turn) and end.
//!
//! Without `--rerun` none of this runs: the runner builds no view of a step at all
//! ([`tenon_task::eval::Hooks::on_step`]), and a recording changes nothing the episodes see (the
//! simulator's whole frame is drawn by a copy of its camera), so the same bits come out. The
//! SDK is behind the `rerun` feature of `tenon-cli`; a `tenon` built without it says so when
//! given `--rerun`.

use std::path::PathBuf;

use anyhow::Result;
use tenon_task::eval::StepView;
use tenon_task::{FullFrame, SimTruth, TcsThresholds};

/// The recording options of `tenon eval` and `tenon train`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RerunArgs {
    /// Record every step to this rerun recording (`.rrd`), for the rerun viewer: the crop and
    /// the frame, the TCP and the hole estimate in 3D, the wrench against table 2's
    /// thresholds, the action and the Q-values (docs/evaluation.md, "Recording for rerun").
    /// Needs a tenon built with `--features rerun`.
    #[arg(long, value_name = "FILE.rrd")]
    pub rerun: Option<PathBuf>,
    /// Also stream the recording to a rerun viewer, spawning one (`rerun`, from `pip install
    /// rerun-sdk`, on the PATH) if none is listening.
    #[arg(long, requires = "rerun")]
    pub rerun_spawn: bool,
}

/// A moment of an episode, owned, as the recording thread takes it.
#[cfg_attr(not(feature = "rerun"), allow(dead_code))]
#[derive(Debug, Clone)]
pub struct Moment {
    row: String,
    episode: u32,
    seed: u64,
    crop: Option<Vec<u8>>,
    frame: Option<FullFrame>,
    pose: [f64; 6],
    wrench: [f64; 6],
    step: Option<StepDone>,
    values: Option<Vec<f32>>,
    aasm_turn_rad: f64,
    observed_from_hole: tenon_core::Pose,
    truth: Option<SimTruth>,
}

/// What a step did.
#[cfg_attr(not(feature = "rerun"), allow(dead_code))]
#[derive(Debug, Clone, Copy)]
struct StepDone {
    number: u32,
    action: tenon_core::Action,
    reward: f64,
    level: tenon_task::Level,
    retreats: u32,
    success: bool,
    aborted: bool,
    ended: bool,
}

impl Moment {
    /// The owned copy of `view`.
    pub fn of(view: &StepView<'_>) -> Self {
        Self {
            row: view.row.to_owned(),
            episode: view.episode,
            seed: view.seed,
            crop: view.observation.image.clone(),
            frame: view.frame.clone(),
            pose: view.observation.pose,
            wrench: view.observation.wrench,
            step: view.step.map(|(action, r)| StepDone {
                number: r.info.steps,
                action,
                reward: r.reward,
                level: r.info.tcs_level,
                retreats: r.info.retreats,
                success: r.info.success,
                aborted: r.info.aborted,
                ended: r.terminated || r.truncated,
            }),
            values: view.values.map(<[f32]>::to_vec),
            aasm_turn_rad: view.aasm_turn_rad,
            observed_from_hole: view.observed_from_hole,
            truth: view.truth.clone(),
        }
    }
}

/// A recording in progress: a [`Recorder::sink`] sees each moment, then [`Recorder::finish`].
pub struct Recorder {
    inner: imp::Inner,
    path: PathBuf,
}

impl Recorder {
    /// Opens the recording of `args`, if it asks for one: the file is created (an existing
    /// one is refused) before anything runs. `app` names the run in the viewer (`tenon eval`),
    /// `thresholds` are the TCS's of the task.
    pub fn open(
        args: &RerunArgs,
        app: &'static str,
        thresholds: &TcsThresholds,
    ) -> Result<Option<Self>> {
        let Some(path) = &args.rerun else {
            return Ok(None);
        };
        if path.extension().and_then(|e| e.to_str()) != Some("rrd") {
            anyhow::bail!("--rerun {}: give a .rrd file", path.display());
        }
        tenon_core::output::resolve_target(path)
            .map_err(|e| anyhow::anyhow!("--rerun {}: {e}", path.display()))?;
        if path.exists() {
            anyhow::bail!(
                "--rerun {}: the file exists; give another (a recording is never overwritten)",
                path.display()
            );
        }
        let inner = imp::Inner::open(path, args.rerun_spawn, app, thresholds)?;
        Ok(Some(Self {
            inner,
            path: path.clone(),
        }))
    }

    /// What hands each moment to the recording thread, as an owned copy, never waiting on
    /// it: the watcher of an evaluation's runner or of the trainer. Drop it before
    /// [`Recorder::finish`]: the recording ends when every sink is gone.
    pub fn sink(&self) -> Box<dyn FnMut(&StepView<'_>) + Send> {
        let tx = self.inner.sender();
        Box::new(move |view| {
            if let Some(tx) = &tx {
                // A thread that stopped on an error says so in `finish`.
                let _ = tx.send(Moment::of(view));
            }
        })
    }

    /// Waits for the recording thread to log every moment and the file to be written; its
    /// error, if it had one. Returns the number of moments recorded.
    pub fn finish(self) -> Result<u64> {
        let n = self.inner.finish()?;
        println!(
            "wrote {} ({n} moments; open it with `rerun {}`)",
            self.path.display(),
            self.path.display()
        );
        Ok(n)
    }
}

#[cfg(not(feature = "rerun"))]
mod imp {
    //! A `tenon` built without the rerun SDK: `--rerun` is refused before anything runs.

    use std::path::Path;

    use anyhow::{Result, bail};
    use tenon_task::TcsThresholds;

    use crate::record::Moment;

    pub(super) enum Inner {}

    impl Inner {
        pub(super) fn open(_: &Path, _: bool, _: &'static str, _: &TcsThresholds) -> Result<Self> {
            bail!(
                "--rerun: this tenon was built without the rerun SDK; build it with \
                 `cargo build --release -p tenon-cli --features rerun`"
            )
        }

        pub(super) fn sender(&self) -> Option<std::sync::mpsc::Sender<Moment>> {
            match *self {}
        }

        pub(super) fn finish(self) -> Result<u64> {
            match self {}
        }
    }
}

#[cfg(feature = "rerun")]
mod imp {
    //! The recording thread and what it logs.

    use std::path::Path;
    use std::sync::mpsc;
    use std::thread::JoinHandle;

    use anyhow::{Context, Result, anyhow};
    use image::ExtendedColorType;
    use image::codecs::jpeg::JpegEncoder;
    use re_sdk::{RecordingStream, RecordingStreamBuilder};
    use re_sdk_types::archetypes::{
        BarChart, Boxes3D, Cylinders3D, EncodedImage, Image, LineStrips2D, LineStrips3D, Points3D,
        Scalars, SeriesLines, TextLog, Transform3D, TransformAxes3D, ViewCoordinates,
    };
    use re_sdk_types::components::{FillMode, MediaType, RotationQuat};
    use re_sdk_types::datatypes::Quaternion;
    use tenon_core::Vector3;
    use tenon_core::geometry::{HoleShape, PegShape};
    use tenon_core::pose::rotation_from_rotvec;
    use tenon_task::{Level, SimTruth, TcsThresholds};

    use crate::record::Moment;

    const AXES: [&str; 6] = ["Fx", "Fy", "Fz", "Mx", "My", "Mz"];

    pub(super) struct Inner {
        tx: Option<mpsc::Sender<Moment>>,
        thread: Option<JoinHandle<Result<u64>>>,
    }

    impl Inner {
        pub(super) fn open(
            path: &Path,
            spawn: bool,
            app: &'static str,
            thresholds: &TcsThresholds,
        ) -> Result<Self> {
            let rec = RecordingStreamBuilder::new(app)
                .save(path)
                .with_context(|| format!("--rerun {}", path.display()))?;
            if spawn {
                rec.spawn()
                    .context("--rerun-spawn: starting or reaching a rerun viewer")?;
            }
            log_static(&rec, thresholds)?;
            let th = *thresholds;
            let (tx, rx) = mpsc::channel::<Moment>();
            let thread = std::thread::Builder::new()
                .name("rerun recording".into())
                .spawn(move || record(&rec, &rx, th))
                .context("starting the recording thread")?;
            Ok(Self {
                tx: Some(tx),
                thread: Some(thread),
            })
        }

        pub(super) fn sender(&self) -> Option<mpsc::Sender<Moment>> {
            self.tx.clone()
        }

        pub(super) fn finish(mut self) -> Result<u64> {
            self.tx = None;
            let thread = self
                .thread
                .take()
                .ok_or_else(|| anyhow!("recording finished twice"))?;
            thread
                .join()
                .map_err(|_| anyhow!("the recording thread panicked"))?
        }
    }

    impl Drop for Inner {
        fn drop(&mut self) {
            // An error elsewhere ends the run: what was recorded up to it is still written.
            self.tx = None;
            if let Some(t) = self.thread.take() {
                let _ = t.join();
            }
        }
    }

    /// What does not change over the recording: the axes, the styles of the series.
    fn log_static(rec: &RecordingStream, th: &TcsThresholds) -> Result<()> {
        rec.log_static("world", &ViewCoordinates::RIGHT_HAND_Z_UP())?;
        rec.log_static("world/tcp", &TransformAxes3D::new(0.01f32))?;
        rec.log_static(
            "world/estimate",
            &Points3D::new([[0.0f32, 0.0, 0.0]])
                .with_radii([0.0004f32])
                .with_colors([0x2080_ffffu32])
                .with_labels(["hole estimate"]),
        )?;
        for (k, axis) in AXES.iter().enumerate() {
            rec.log_static(
                format!("wrench/{axis}/value"),
                &SeriesLines::new()
                    .with_names([*axis])
                    .with_colors([0x2050_a0ffu32])
                    .with_widths([1.5f32]),
            )?;
            for (name, dangerous, color) in [
                ("warning", false, 0xe0a0_20ffu32),
                ("dangerous", true, 0xd030_30ff),
            ] {
                let t = threshold(th, k, dangerous);
                rec.log_static(
                    format!("wrench/{axis}/{name}"),
                    &SeriesLines::new()
                        .with_names([format!("+{name} {t}"), format!("-{name} {t}")])
                        .with_colors([color, color])
                        .with_widths([1.0f32, 1.0]),
                )?;
            }
        }
        Ok(())
    }

    /// Table 2's warning or dangerous threshold of wrench component `axis` (N or N m).
    fn threshold(th: &TcsThresholds, axis: usize, dangerous: bool) -> f64 {
        let (force, torque) = if dangerous {
            (th.dangerous_force_n, th.dangerous_torque_nm)
        } else {
            (th.warning_force_n, th.warning_torque_nm)
        };
        if axis < 3 {
            force[axis]
        } else {
            torque[axis - 3]
        }
    }

    /// The recording thread: every moment, in order, until the channel closes.
    fn record(
        rec: &RecordingStream,
        rx: &mpsc::Receiver<Moment>,
        th: TcsThresholds,
    ) -> Result<u64> {
        let mut n = 0u64;
        let mut episodes = 0i64;
        for m in rx {
            if m.step.is_none() {
                episodes += 1;
            }
            rec.set_time_sequence("step", n as i64);
            rec.set_time_sequence("episode", episodes - 1);
            rec.set_time_sequence("episode_step", m.step.map_or(0, |s| i64::from(s.number)));
            log_moment(rec, &m, &th)?;
            n += 1;
        }
        rec.flush_blocking()
            .map_err(|e| anyhow!("writing the recording: {e}"))?;
        Ok(n)
    }

    /// One moment's entities.
    fn log_moment(rec: &RecordingStream, m: &Moment, th: &TcsThresholds) -> Result<()> {
        if let Some(px) = &m.crop {
            let side = (px.len() as f64).sqrt() as u32;
            rec.log("camera/crop", &Image::from_l8(px.clone(), [side, side]))?;
        }
        if let Some(f) = &m.frame {
            rec.log("camera/frame", &jpeg(&f.image)?)?;
            let mut quad: Vec<[f32; 2]> = f
                .roi_px
                .iter()
                .map(|p| [p[0] as f32, p[1] as f32])
                .collect();
            quad.push(quad[0]);
            rec.log(
                "camera/frame/roi",
                &LineStrips2D::new([quad])
                    .with_colors([0x30c0_30ffu32])
                    .with_labels(["the agent's crop"]),
            )?;
        }
        let p = m.pose;
        let tcp = tenon_core::Pose::new(
            Vector3::new(p[0], p[1], p[2]),
            rotation_from_rotvec(&Vector3::new(p[3], p[4], p[5])),
        );
        rec.log("world/tcp", &transform(&tcp))?;
        if let Some(t) = &m.truth {
            log_truth(rec, m, t)?;
        }
        for (k, axis) in AXES.iter().enumerate() {
            rec.log(
                format!("wrench/{axis}/value"),
                &Scalars::single(m.wrench[k]),
            )?;
            for (name, dangerous) in [("warning", false), ("dangerous", true)] {
                let t = threshold(th, k, dangerous);
                rec.log(format!("wrench/{axis}/{name}"), &Scalars::new([t, -t]))?;
            }
        }
        match m.step {
            None => {
                rec.log(
                    "log",
                    &TextLog::new(format!(
                        "{} episode {} (seed {}): AASM turned the wrist {:.1} deg",
                        m.row,
                        m.episode,
                        m.seed,
                        m.aasm_turn_rad.to_degrees()
                    ))
                    .with_level("INFO"),
                )?;
                rec.log(
                    "agent/aasm_turn_deg",
                    &Scalars::single(m.aasm_turn_rad.to_degrees()),
                )?;
            }
            Some(s) => {
                rec.log("agent/action", &Scalars::single(s.action.index() as f64))?;
                rec.log("agent/reward", &Scalars::single(s.reward))?;
                let level = match s.level {
                    Level::Safe => 0.0,
                    Level::Warning => 1.0,
                    Level::Dangerous => 2.0,
                };
                rec.log("agent/tcs_level", &Scalars::single(level))?;
                if let Some(q) = &m.values {
                    rec.log("agent/q_values", &BarChart::new(q.clone()))?;
                }
                let mut line = format!(
                    "step {}: {} (action {}), reward {:.4}, TCS {:?}",
                    s.number,
                    s.action.label(),
                    s.action.index(),
                    s.reward,
                    s.level
                );
                if s.retreats > 0 {
                    line.push_str(&format!(
                        ", {} retreat(s) to the Latest Safe Pose",
                        s.retreats
                    ));
                }
                rec.log(
                    "log",
                    &TextLog::new(line).with_level(match s.level {
                        Level::Safe => "DEBUG",
                        Level::Warning => "WARN",
                        Level::Dangerous => "ERROR",
                    }),
                )?;
                if s.ended {
                    let how = if s.success {
                        "inserted"
                    } else if s.aborted {
                        "aborted by the TCS"
                    } else {
                        "not inserted (step limit)"
                    };
                    rec.log(
                        "log",
                        &TextLog::new(format!(
                            "{} episode {} ended after {} steps: {how}",
                            m.row, m.episode, s.number
                        ))
                        .with_level("INFO"),
                    )?;
                }
            }
        }
        Ok(())
    }

    /// The simulator's truth, in the estimated hole frame: the true hole's frame is where the
    /// estimate's error and turn put it.
    fn log_truth(rec: &RecordingStream, m: &Moment, t: &SimTruth) -> Result<()> {
        rec.log("world/truth", &transform(&m.observed_from_hole))?;
        let g = t.geometry;
        if m.step.is_none() {
            // The hole's mouth and the plate, once an episode (they do not move).
            let mouth = match g.hole.shape {
                HoleShape::Round { radius_m, .. } => outline(&[radius_m]),
                HoleShape::Rectangular {
                    half_x_m, half_y_m, ..
                } => outline(&[half_x_m, half_y_m]),
            };
            let (t_plate, w_plate) = (
                g.hole.plate_thickness_m as f32,
                g.hole.plate_half_width_m as f32,
            );
            rec.log(
                "world/truth/hole",
                &LineStrips3D::new([mouth])
                    .with_colors([0xc828_28ffu32])
                    .with_labels(["true hole (simulator truth)"]),
            )?;
            rec.log(
                "world/truth/plate",
                &Boxes3D::from_centers_and_half_sizes(
                    [[0.0f32, 0.0, -t_plate / 2.0]],
                    [[w_plate, w_plate, t_plate / 2.0]],
                )
                .with_colors([0x969ba560u32])
                .with_fill_mode(FillMode::Solid),
            )?;
        }
        rec.log("world/truth/peg", &transform(&t.hole_from_peg))?;
        let length = g.peg.length_m as f32;
        match g.peg.shape {
            PegShape::Round { radius_m } => rec.log(
                "world/truth/peg/body",
                &Cylinders3D::from_lengths_and_radii([length], [radius_m as f32])
                    .with_centers([[0.0f32, 0.0, length / 2.0]])
                    .with_colors([0x466e_bec0u32])
                    .with_labels(["peg (simulator truth)"]),
            )?,
            PegShape::Rectangular { half_x_m, half_y_m } => rec.log(
                "world/truth/peg/body",
                &Boxes3D::from_centers_and_half_sizes(
                    [[0.0f32, 0.0, length / 2.0]],
                    [[half_x_m as f32, half_y_m as f32, length / 2.0]],
                )
                .with_colors([0x466e_bec0u32])
                .with_labels(["peg (simulator truth)"]),
            )?,
        }
        let points: Vec<[f32; 3]> = t
            .contacts
            .iter()
            .map(|(x, _)| [x[0] as f32, x[1] as f32, x[2] as f32])
            .collect();
        // A contact of 1 N is 0.2 mm across, 100 N 1 mm: the radius grows with the force's
        // logarithm, so that both show.
        let radii: Vec<f32> = t
            .contacts
            .iter()
            .map(|(_, f)| (0.1e-3 + 0.2e-3 * (1.0 + f.max(0.0)).log10()) as f32)
            .collect();
        let labels: Vec<String> = t
            .contacts
            .iter()
            .map(|(_, f)| format!("{f:.1} N"))
            .collect();
        rec.log(
            "world/truth/contacts",
            &Points3D::new(points)
                .with_radii(radii)
                .with_colors([0xff40_40ffu32])
                .with_labels(labels),
        )?;
        Ok(())
    }

    /// The closed outline of a round (`[r]`) or rectangular (`[hx, hy]`) mouth, at the
    /// plate's surface.
    fn outline(half: &[f64]) -> Vec<[f32; 3]> {
        let z = 0.0;
        match half {
            [r] => (0..=64)
                .map(|k| {
                    let a = std::f64::consts::TAU * f64::from(k) / 64.0;
                    [(r * a.cos()) as f32, (r * a.sin()) as f32, z]
                })
                .collect(),
            [hx, hy, ..] => {
                let (x, y) = (*hx as f32, *hy as f32);
                vec![[-x, -y, z], [x, -y, z], [x, y, z], [-x, y, z], [-x, -y, z]]
            }
            [] => Vec::new(),
        }
    }

    /// A whole frame as JPEG (quality 90): a 640 x 480 frame is about 300 kB raw, which a
    /// recording of every step cannot afford; the crop, the agent's input, is kept exact.
    fn jpeg(image: &tenon_core::image::GrayImage) -> Result<EncodedImage> {
        let (w, h) = (image.width, image.height);
        if image.pixels.len() != w * h || w == 0 || h == 0 {
            anyhow::bail!(
                "a camera frame of {w} x {h} with {} pixels",
                image.pixels.len()
            );
        }
        let mut bytes = Vec::new();
        JpegEncoder::new_with_quality(&mut bytes, 90)
            .encode(
                &image.pixels,
                u32::try_from(w)?,
                u32::try_from(h)?,
                ExtendedColorType::L8,
            )
            .context("encoding a camera frame as JPEG")?;
        Ok(EncodedImage::from_file_contents(bytes).with_media_type(MediaType::jpeg()))
    }

    /// A pose as rerun's transform of a child entity in its parent's frame.
    fn transform(pose: &tenon_core::Pose) -> Transform3D {
        let (t, q) = (pose.translation_m, pose.rotation.quaternion());
        Transform3D::from_translation([t.x as f32, t.y as f32, t.z as f32]).with_quaternion(
            RotationQuat::from(Quaternion::from_xyzw([
                q.i as f32, q.j as f32, q.k as f32, q.w as f32,
            ])),
        )
    }
}
