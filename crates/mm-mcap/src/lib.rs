//! `mm-mcap`: episode logs in [MCAP](https://mcap.dev), written with the
//! official Foxglove SDK (`foxglove` crate) and its message schemas, so that
//! Foxglove opens them directly and Rerun reads their images and
//! transforms.
//!
//! The crate knows nothing of the simulator: a caller describes an episode
//! as plain data ([`Episode`]: frames of poses, maps and events) and
//! [`write_episode`] writes one file. Log time is simulation time (nanoseconds
//! from the episode's start). The topics, each with its schema:
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/map/global` | `foxglove.Grid` | the scene's occupancy, once, frame `world` |
//! | `/map/local` | `foxglove.Grid` | the robot-centric map of each step, frame `base_link` |
//! | `/map/local/image` | `foxglove.RawImage` | the same map as a `mono8` image (Rerun) |
//! | `/tf` | `foxglove.FrameTransforms` | `world -> base_link` and every arm link, each step |
//! | `/ee/planned` | `foxglove.PosesInFrame` | the motion generator's EE path so far (every [`PATH_EVERY`] steps), frame `world` |
//! | `/ee/achieved` | `foxglove.PosesInFrame` | the achieved EE path so far (likewise), frame `world` |
//! | `/events` | `foxglove.SceneUpdate` | a marker at each IK failure (red) and collision (orange) |
//!
//! The run's identity (scene, method, seed, episode, config hash, git
//! revision) is an MCAP metadata record named `run`; the resolved
//! configuration is an attachment, `config.toml`.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use foxglove::messages::{
    Color, FrameTransform, FrameTransforms, Grid, PackedElementField, Pose, PosesInFrame,
    Quaternion, RawImage, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector2, Vector3,
    packed_element_field::NumericType,
};
use foxglove::{Context, McapAttachment};
use nalgebra::{Isometry3, Point3};

/// The topics of an episode log, in the order of the table above.
pub const TOPICS: [&str; 7] = [
    "/map/global",
    "/map/local",
    "/map/local/image",
    "/tf",
    "/ee/planned",
    "/ee/achieved",
    "/events",
];

/// What can go wrong writing a log.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The file could not be written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The MCAP writer refused.
    #[error("{}: {message}", path.display())]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The writer's message.
        message: String,
    },
    /// The episode's data are inconsistent (a grid whose cells do not match
    /// its size, frames whose link counts differ from the names).
    #[error("{0}")]
    Invalid(String),
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// An occupancy grid: `rows x cols` cells of `resolution` metres, row-major
/// from the corner at `origin` (x along columns, y along rows, in the grid's
/// frame), each cell 0 (free) to 100 (occupied).
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    /// The pose of the grid's corner cell's corner in its frame.
    pub origin: Isometry3<f64>,
    /// Cell size, metres.
    pub resolution: f64,
    /// Columns (along x).
    pub cols: u32,
    /// Rows (along y).
    pub rows: u32,
    /// `rows * cols` values, 0 to 100.
    pub cells: Vec<u8>,
}

impl OccupancyGrid {
    fn check(&self, what: &str) -> Result<()> {
        let n = self.rows as usize * self.cols as usize;
        if self.cells.len() != n {
            return Err(Error::Invalid(format!(
                "{what}: {} cells for a {} x {} grid",
                self.cells.len(),
                self.rows,
                self.cols
            )));
        }
        if !self.resolution.is_finite() || self.resolution <= 0.0 {
            return Err(Error::Invalid(format!(
                "{what}: resolution {} is not positive",
                self.resolution
            )));
        }
        Ok(())
    }
}

/// One step of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Simulation time from the episode's start, seconds.
    pub time_s: f64,
    /// The base in the world.
    pub base: Isometry3<f64>,
    /// Each arm link's pose in the base frame, in the order of
    /// [`Episode::link_names`].
    pub links: Vec<Isometry3<f64>>,
    /// The robot-centric map, in the base frame.
    pub local_map: OccupancyGrid,
    /// The motion generator's EE pose this step, world frame.
    pub planned_ee: Isometry3<f64>,
    /// The achieved EE pose, world frame.
    pub achieved_ee: Isometry3<f64>,
    /// IK failed this step.
    pub ik_failed: bool,
    /// The base collided this step.
    pub collided: bool,
}

/// Who made an episode: the `run` metadata record.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RunInfo {
    /// Scene name.
    pub scene: String,
    /// Method name.
    pub method: String,
    /// Run seed.
    pub seed: u64,
    /// Evaluation episode index.
    pub episode: u64,
    /// The run's configuration hash.
    pub config_hash: String,
    /// The code's git revision, when known.
    pub git_rev: Option<String>,
    /// The resolved configuration (attached as `config.toml`).
    pub config_toml: String,
}

/// One episode to log.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode<'a> {
    /// The run.
    pub info: &'a RunInfo,
    /// The arm links' frame names (children of `base_link`).
    pub link_names: &'a [String],
    /// The scene's occupancy, world frame.
    pub global_map: &'a OccupancyGrid,
    /// The steps.
    pub frames: &'a [Frame],
}

/// The EE paths are published every this many steps (and at the last).
pub const PATH_EVERY: usize = 5;

/// Messages written per topic.
pub type Counts = BTreeMap<&'static str, usize>;

fn v3(x: f64, y: f64, z: f64) -> Vector3 {
    Vector3 { x, y, z }
}

fn quat(iso: &Isometry3<f64>) -> Quaternion {
    let q = iso.rotation.quaternion();
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

fn pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    Pose {
        position: Some(v3(t.x, t.y, t.z)),
        orientation: Some(quat(iso)),
    }
}

fn stamp(nanos: u64) -> Timestamp {
    Timestamp::new(
        (nanos / 1_000_000_000) as u32,
        (nanos % 1_000_000_000) as u32,
    )
}

fn grid(g: &OccupancyGrid, frame: &str, nanos: u64) -> Grid {
    Grid {
        timestamp: Some(stamp(nanos)),
        frame_id: frame.into(),
        pose: Some(pose(&g.origin)),
        column_count: g.cols,
        cell_size: Some(Vector2 {
            x: g.resolution,
            y: g.resolution,
        }),
        row_stride: g.cols,
        cell_stride: 1,
        fields: vec![PackedElementField {
            name: "occupancy".into(),
            offset: 0,
            r#type: NumericType::Uint8 as i32,
        }],
        data: g.cells.clone().into(),
    }
}

fn transform(parent: &str, child: &str, iso: &Isometry3<f64>, nanos: u64) -> FrameTransform {
    let t = iso.translation.vector;
    FrameTransform {
        timestamp: Some(stamp(nanos)),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(v3(t.x, t.y, t.z)),
        rotation: Some(quat(iso)),
    }
}

fn marker(id: String, at: Point3<f64>, color: Color, nanos: u64) -> SceneEntity {
    SceneEntity {
        timestamp: Some(stamp(nanos)),
        frame_id: "world".into(),
        id,
        spheres: vec![SpherePrimitive {
            pose: Some(pose(&Isometry3::translation(at.x, at.y, at.z))),
            size: Some(v3(0.25, 0.25, 0.25)),
            color: Some(color),
        }],
        ..Default::default()
    }
}

/// Writes `episode` to `path` (through a temporary file renamed into
/// place) and returns the messages written per topic.
pub fn write_episode(path: &Path, episode: &Episode<'_>) -> Result<Counts> {
    episode.global_map.check("global map")?;
    for (i, f) in episode.frames.iter().enumerate() {
        f.local_map.check(&format!("frame {i}: local map"))?;
        if f.links.len() != episode.link_names.len() {
            return Err(Error::Invalid(format!(
                "frame {i}: {} link poses for {} link names",
                f.links.len(),
                episode.link_names.len()
            )));
        }
        if !f.time_s.is_finite() || f.time_s < 0.0 {
            return Err(Error::Invalid(format!(
                "frame {i}: time {} s is not a finite, non-negative time",
                f.time_s
            )));
        }
    }
    let io = |source| Error::Io {
        path: path.to_owned(),
        source,
    };
    let mcap = |e: foxglove::FoxgloveError| Error::Mcap {
        path: path.to_owned(),
        message: e.to_string(),
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let tmp = path.with_extension("mcap.tmp");
    let file = File::create(&tmp).map_err(io)?;
    // A context of its own: logs written at the same time in other threads
    // do not see each other's channels.
    let ctx = Context::new();
    let writer = ctx
        .mcap_writer()
        .create(BufWriter::new(file))
        .map_err(mcap)?;
    let info = episode.info;
    let mut meta = BTreeMap::new();
    meta.insert("scene".to_owned(), info.scene.clone());
    meta.insert("method".to_owned(), info.method.clone());
    meta.insert("seed".to_owned(), info.seed.to_string());
    meta.insert("episode".to_owned(), info.episode.to_string());
    meta.insert("config_hash".to_owned(), info.config_hash.clone());
    meta.insert(
        "git_rev".to_owned(),
        info.git_rev.clone().unwrap_or_else(|| "unknown".into()),
    );
    writer.write_metadata("run", meta).map_err(mcap)?;
    writer
        .attach(&McapAttachment {
            log_time: 0,
            create_time: 0,
            name: "config.toml".into(),
            media_type: "application/toml".into(),
            data: Cow::Borrowed(info.config_toml.as_bytes()),
        })
        .map_err(mcap)?;

    let global = ctx.channel_builder(TOPICS[0]).build::<Grid>();
    let local = ctx.channel_builder(TOPICS[1]).build::<Grid>();
    let image = ctx.channel_builder(TOPICS[2]).build::<RawImage>();
    let tf = ctx.channel_builder(TOPICS[3]).build::<FrameTransforms>();
    let planned = ctx.channel_builder(TOPICS[4]).build::<PosesInFrame>();
    let achieved = ctx.channel_builder(TOPICS[5]).build::<PosesInFrame>();
    let events = ctx.channel_builder(TOPICS[6]).build::<SceneUpdate>();
    let mut counts: Counts = TOPICS.iter().map(|t| (*t, 0)).collect();
    let mut count = |topic: &'static str| *counts.entry(topic).or_default() += 1;

    global.log_with_time(&grid(episode.global_map, "world", 0), 0u64);
    count(TOPICS[0]);
    let mut planned_path = Vec::with_capacity(episode.frames.len());
    let mut achieved_path = Vec::with_capacity(episode.frames.len());
    let red = Color {
        r: 0.85,
        g: 0.1,
        b: 0.1,
        a: 0.9,
    };
    let orange = Color {
        r: 1.0,
        g: 0.55,
        b: 0.0,
        a: 0.9,
    };
    for (i, f) in episode.frames.iter().enumerate() {
        let t = (f.time_s * 1e9).round() as u64;
        local.log_with_time(&grid(&f.local_map, "base_link", t), t);
        count(TOPICS[1]);
        // mono8, occupied cells white; image row 0 is the grid's last row
        // (images grow downwards, grids upwards).
        let (rows, cols) = (f.local_map.rows as usize, f.local_map.cols as usize);
        let mut pixels = Vec::with_capacity(rows * cols);
        for r in (0..rows).rev() {
            pixels.extend(
                f.local_map.cells[r * cols..(r + 1) * cols]
                    .iter()
                    .map(|&c| (u32::from(c.min(100)) * 255 / 100) as u8),
            );
        }
        image.log_with_time(
            &RawImage {
                timestamp: Some(stamp(t)),
                frame_id: "base_link".into(),
                width: f.local_map.cols,
                height: f.local_map.rows,
                encoding: "mono8".into(),
                step: f.local_map.cols,
                data: pixels.into(),
            },
            t,
        );
        count(TOPICS[2]);
        let mut transforms = vec![transform("world", "base_link", &f.base, t)];
        for (name, link) in episode.link_names.iter().zip(&f.links) {
            transforms.push(transform("base_link", name, link, t));
        }
        tf.log_with_time(&FrameTransforms { transforms }, t);
        count(TOPICS[3]);
        planned_path.push(pose(&f.planned_ee));
        achieved_path.push(pose(&f.achieved_ee));
        // The paths so far, every `PATH_EVERY` steps and at the last: a
        // message per step would grow the file with the square of the
        // episode's length.
        let publish_paths = i % PATH_EVERY == 0 || i + 1 == episode.frames.len();
        for (channel, path, topic) in [
            (&planned, &planned_path, TOPICS[4]),
            (&achieved, &achieved_path, TOPICS[5]),
        ] {
            if !publish_paths {
                continue;
            }
            channel.log_with_time(
                &PosesInFrame {
                    timestamp: Some(stamp(t)),
                    frame_id: "world".into(),
                    poses: path.clone(),
                },
                t,
            );
            count(topic);
        }
        let at = f.base.translation.vector;
        let mut entities = Vec::new();
        if f.ik_failed {
            entities.push(marker(
                format!("ik-failure-{i}"),
                Point3::new(at.x, at.y, 1.2),
                red,
                t,
            ));
        }
        if f.collided {
            entities.push(marker(
                format!("collision-{i}"),
                Point3::new(at.x, at.y, 0.3),
                orange,
                t,
            ));
        }
        if !entities.is_empty() {
            events.log_with_time(
                &SceneUpdate {
                    deletions: vec![],
                    entities,
                },
                t,
            );
            count(TOPICS[6]);
        }
    }
    writer.close().map_err(mcap)?;
    std::fs::rename(&tmp, path).map_err(io)?;
    Ok(counts)
}
