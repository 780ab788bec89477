//! A log read back with the `mcap` reader: channels, schemas, message
//! counts, the `run` metadata record and the config attachment.

use std::collections::BTreeMap;

use mm_mcap::{Episode, Frame, OccupancyGrid, RunInfo, TOPICS, write_episode};
use nalgebra::{Isometry3, Vector3};

fn grid(rows: u32, cols: u32) -> OccupancyGrid {
    OccupancyGrid {
        origin: Isometry3::translation(-1.5, -1.5, 0.0),
        resolution: 0.1,
        cols,
        rows,
        cells: (0..rows * cols)
            .map(|i| if i % 7 == 0 { 100 } else { 0 })
            .collect(),
    }
}

fn frame(i: usize, links: usize) -> Frame {
    let t = i as f64 * 0.1;
    Frame {
        time_s: t,
        base: Isometry3::new(Vector3::new(t, 0.0, 0.0), Vector3::z() * 0.1 * t),
        links: (0..links)
            .map(|k| Isometry3::translation(0.0, 0.0, 0.1 * k as f64))
            .collect(),
        local_map: grid(30, 30),
        planned_ee: Isometry3::translation(t, 0.5, 1.0),
        achieved_ee: Isometry3::translation(t, 0.45, 1.0),
        ik_failed: i == 2,
        collided: i == 3 || i == 4,
    }
}

fn info() -> RunInfo {
    RunInfo {
        scene: "cross-room".into(),
        method: "ours".into(),
        seed: 1,
        episode: 0,
        config_hash: "0123456789abcdef".into(),
        git_rev: Some("abc".into()),
        config_toml: "[run]\nseeds = 1\n".into(),
    }
}

#[test]
fn a_log_reads_back_with_its_channels_schemas_counts_metadata_and_config() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("ep.mcap");
    let names: Vec<String> = (1..=6).map(|k| format!("ur5_link_{k}")).collect();
    let frames: Vec<Frame> = (0..5).map(|i| frame(i, names.len())).collect();
    let info = info();
    let global = grid(40, 60);
    let counts = write_episode(
        &path,
        &Episode {
            info: &info,
            link_names: &names,
            global_map: &global,
            frames: &frames,
        },
    )
    .expect("write");
    let expected: BTreeMap<&str, usize> = [
        ("/map/global", 1),
        ("/map/local", 5),
        ("/map/local/image", 5),
        ("/tf", 5),
        ("/ee/planned", 2),
        ("/ee/achieved", 2),
        ("/events", 3),
    ]
    .into_iter()
    .collect();
    assert_eq!(counts, expected);
    assert!(!dir.path().join("ep.mcap.tmp").exists());

    let bytes = std::fs::read(&path).expect("read");
    let mut read: BTreeMap<String, (String, String, usize)> = BTreeMap::new();
    let mut last_time = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).expect("stream") {
        let m = m.expect("message");
        let schema = m.channel.schema.as_ref().expect("schema");
        let e = read
            .entry(m.channel.topic.clone())
            .or_insert_with(|| (schema.name.clone(), schema.encoding.clone(), 0));
        e.2 += 1;
        let prev = last_time.insert(m.channel.topic.clone(), m.log_time);
        assert!(prev.is_none_or(|p| p <= m.log_time), "log time goes back");
    }
    let schemas: BTreeMap<&str, &str> = [
        ("/map/global", "foxglove.Grid"),
        ("/map/local", "foxglove.Grid"),
        ("/map/local/image", "foxglove.RawImage"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/ee/planned", "foxglove.PosesInFrame"),
        ("/ee/achieved", "foxglove.PosesInFrame"),
        ("/events", "foxglove.SceneUpdate"),
    ]
    .into_iter()
    .collect();
    assert_eq!(read.len(), TOPICS.len());
    for (topic, (schema, encoding, n)) in &read {
        assert_eq!(schemas[topic.as_str()], schema, "{topic}");
        assert_eq!(encoding, "protobuf", "{topic}");
        assert_eq!(expected[topic.as_str()], *n, "{topic}");
    }
    // Simulation time as log time: the last step at 0.4 s.
    assert_eq!(last_time["/tf"], 400_000_000);

    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("has one");
    assert_eq!(summary.metadata_indexes.len(), 1);
    let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).expect("metadata");
    assert_eq!(meta.name, "run");
    assert_eq!(meta.metadata["scene"], "cross-room");
    assert_eq!(meta.metadata["config_hash"], "0123456789abcdef");
    assert_eq!(meta.metadata["seed"], "1");
    assert_eq!(summary.attachment_indexes.len(), 1);
    let att = mcap::read::attachment(&bytes, &summary.attachment_indexes[0]).expect("attachment");
    assert_eq!(att.name, "config.toml");
    assert_eq!(&*att.data, info.config_toml.as_bytes());
}

#[test]
fn inconsistent_episodes_are_refused_and_write_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("bad.mcap");
    let names = vec!["a".to_owned()];
    let info = info();
    let global = grid(4, 4);
    let mut frames = vec![frame(0, 2)];
    let err = write_episode(
        &path,
        &Episode {
            info: &info,
            link_names: &names,
            global_map: &global,
            frames: &frames,
        },
    )
    .expect_err("link count");
    assert!(
        err.to_string().contains("2 link poses for 1 link names"),
        "{err}"
    );
    frames[0] = frame(0, 1);
    frames[0].local_map.cells.pop();
    let err = write_episode(
        &path,
        &Episode {
            info: &info,
            link_names: &names,
            global_map: &global,
            frames: &frames,
        },
    )
    .expect_err("cells");
    assert!(
        err.to_string().contains("899 cells for a 30 x 30 grid"),
        "{err}"
    );
    assert!(!path.exists());
}
