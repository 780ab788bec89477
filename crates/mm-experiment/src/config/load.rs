//! Resolution of a configuration from layered TOML files and overrides.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::types::ExperimentConfig;
use crate::{ConfigError, Result};

/// What to run: names of files under the config root, plus overrides.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Selection {
    /// `configs/scenes/<scene>.toml`.
    pub scene: String,
    /// `configs/methods/<method>.toml`.
    pub method: String,
    /// `configs/profiles/<profile>.toml`.
    pub profile: String,
    /// `section.key=value` overrides, applied last, in order.
    pub overrides: Vec<String>,
}

/// A fully resolved and validated configuration, with where it came from.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ResolvedConfig {
    /// Scene name.
    pub scene: String,
    /// Method name.
    pub method: String,
    /// Profile name.
    pub profile: String,
    /// The layers applied, in order (files, then `--set` overrides).
    pub sources: Vec<String>,
    /// The configuration itself.
    pub config: ExperimentConfig,
}

impl ResolvedConfig {
    /// The configuration as TOML, preceded by comments naming its layers.
    pub fn to_toml(&self) -> String {
        let mut out = format!(
            "# scene = {}, method = {}, profile = {}\n",
            self.scene, self.method, self.profile
        );
        for s in &self.sources {
            out.push_str("# layer: ");
            out.push_str(s);
            out.push('\n');
        }
        out.push_str(&toml::to_string(&self.config).unwrap_or_else(|e| format!("# {e}\n")));
        out
    }
}

/// The names available for a kind of layer (`"scenes"`, `"methods"` or
/// `"profiles"`) under `root`, sorted.
pub fn available(root: &Path, kind: &str) -> Result<Vec<String>> {
    let dir = root.join(kind);
    let entries = std::fs::read_dir(&dir).map_err(|source| ConfigError::Read {
        path: dir.clone(),
        source,
    })?;
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .filter_map(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
        .collect();
    names.sort();
    Ok(names)
}

fn layer_path(root: &Path, kind: &'static str, dir: &str, name: &str) -> Result<PathBuf> {
    let path = root.join(dir).join(format!("{name}.toml"));
    let plain = !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_".contains(c));
    if plain && path.is_file() {
        Ok(path)
    } else {
        Err(ConfigError::Unknown {
            kind,
            name: name.to_owned(),
            available: available(root, dir)?,
        })
    }
}

fn parse_table(source_name: &str, text: &str) -> Result<toml::Table> {
    toml::from_str::<toml::Table>(text).map_err(|e| {
        let line = e.span().map_or(1, |s| {
            text[..s.start.min(text.len())].matches('\n').count() + 1
        });
        ConfigError::Syntax {
            source_name: source_name.to_owned(),
            line,
            message: e.message().trim().replace('\n', " "),
        }
    })
}

/// Merges `layer` into `base`: tables merge key by key, anything else replaces.
fn merge(base: &mut toml::Table, layer: toml::Table) {
    for (k, v) in layer {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(l)) => merge(b, l),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// Parses `a.b.c=value` into a one-key nested table. The value is TOML
/// (`128`, `1e-4`, `true`, `[16, 32, 32]`, `"text"`); anything that does not
/// parse as TOML is taken as a string (`planner.imagination=latent`).
fn parse_override(text: &str) -> Result<toml::Table> {
    let bad = |message: &str| ConfigError::Override {
        text: text.to_owned(),
        message: message.to_owned(),
    };
    let (key, value) = text
        .split_once('=')
        .ok_or_else(|| bad("expected key=value"))?;
    let parts: Vec<&str> = key.trim().split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(bad("the key must be a dotted path such as sac.batch_size"));
    }
    let value = value.trim();
    let value = toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_owned()));
    let mut table = toml::Table::new();
    let mut node = &mut table;
    for p in &parts[..parts.len() - 1] {
        node = node
            .entry((*p).to_owned())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or_else(|| bad("the key path is not a table"))?;
    }
    node.insert(parts[parts.len() - 1].to_owned(), value);
    Ok(table)
}

/// Deserialises and validates the layers merged so far, blaming `source_name`.
fn check(source_name: &str, merged: &toml::Table) -> Result<ExperimentConfig> {
    let invalid = |key: String, message: String| ConfigError::Invalid {
        source_name: source_name.to_owned(),
        key,
        message,
    };
    let config: ExperimentConfig =
        serde_path_to_error::deserialize(toml::Value::Table(merged.clone())).map_err(|e| {
            let key = e.path().to_string();
            invalid(key, e.into_inner().to_string().trim().replace('\n', " "))
        })?;
    config.validate().map_err(|v| invalid(v.key, v.message))?;
    Ok(config)
}

/// Takes a profile's `[methods.<name>]` tables out of `table` and returns
/// the one for `method`: a profile's settings for one method, applied right
/// after the profile (a method file cannot set a key the profile sets, since
/// the profile is applied after it). Every `<name>` must be a method file
/// under `root`, so that a misspelt name is an error, not a silent no-op.
fn method_sections(
    root: &Path,
    source_name: &str,
    table: &mut toml::Table,
    method: &str,
) -> Result<Option<toml::Table>> {
    let Some(sections) = table.remove("methods") else {
        return Ok(None);
    };
    let invalid = |key: String, message: String| ConfigError::Invalid {
        source_name: source_name.to_owned(),
        key,
        message,
    };
    let toml::Value::Table(sections) = sections else {
        return Err(invalid(
            "methods".into(),
            "expected tables `[methods.<method>]`".into(),
        ));
    };
    let known = available(root, "methods")?;
    let mut chosen = None;
    for (name, section) in sections {
        if !known.contains(&name) {
            return Err(invalid(
                format!("methods.{name}"),
                format!("no method `{name}` (available: {})", known.join(", ")),
            ));
        }
        let toml::Value::Table(section) = section else {
            return Err(invalid(
                format!("methods.{name}"),
                "expected a table of settings".into(),
            ));
        };
        if name == method {
            chosen = Some(section);
        }
    }
    Ok(chosen)
}

/// Resolves `selection` against the config root `root` (the `configs/`
/// folder): defaults, then the scene, method and profile files (the
/// profile's `[methods.<method>]` section right after it), then the
/// overrides, each layer checked as it is applied.
pub fn resolve(root: &Path, selection: &Selection) -> Result<ResolvedConfig> {
    let mut layers: Vec<(String, toml::Table)> = Vec::new();
    for (kind, dir, name) in [
        ("scene", "scenes", &selection.scene),
        ("method", "methods", &selection.method),
        ("profile", "profiles", &selection.profile),
    ] {
        let path = layer_path(root, kind, dir, name)?;
        let text = std::fs::read_to_string(&path).map_err(|source| ConfigError::Read {
            path: path.clone(),
            source,
        })?;
        let source_name = path.display().to_string();
        let mut table = parse_table(&source_name, &text)?;
        let per_method = if kind == "profile" {
            method_sections(root, &source_name, &mut table, &selection.method)?
        } else {
            None
        };
        layers.push((source_name.clone(), table));
        if let Some(section) = per_method {
            let name = format!("{source_name} [methods.{}]", selection.method);
            layers.push((name, section));
        }
    }
    for o in &selection.overrides {
        layers.push((format!("--set {o}"), parse_override(o)?));
    }
    let mut merged = toml::Table::new();
    let mut config = ExperimentConfig::default();
    let mut sources = Vec::with_capacity(layers.len());
    for (source_name, table) in layers {
        merge(&mut merged, table);
        config = check(&source_name, &merged)?;
        sources.push(source_name);
    }
    if let Some(other) = &config.method.evaluates {
        let bad = |message: String| ConfigError::Invalid {
            source_name: sources.join(" + "),
            key: "method.evaluates".into(),
            message,
        };
        if *other == selection.method {
            return Err(bad(format!(
                "`{other}` names the method itself: an evaluation variant evaluates another method's networks"
            )));
        }
        layer_path(root, "method", "methods", other)
            .map_err(|e| bad(format!("the method it evaluates: {e}")))?;
    }
    Ok(ResolvedConfig {
        scene: selection.scene.clone(),
        method: selection.method.clone(),
        profile: selection.profile.clone(),
        sources,
        config,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ImaginationMode, Layout, MethodKind};

    fn root() -> tempfile::TempDir {
        let dir = tempfile::tempdir().expect("tempdir");
        for (path, text) in [
            (
                "scenes/cross-room.toml",
                "[scene]\nlayout = \"cross-room\"\nobstacles = 5\n",
            ),
            ("scenes/typo.toml", "[scene]\nobstacels = 5\n"),
            ("scenes/broken.toml", "[scene]\nobstacles = \n"),
            ("methods/ours.toml", "[method]\nkind = \"ours\"\n"),
            ("methods/wrong-type.toml", "[sac]\nbatch_size = \"big\"\n"),
            ("methods/bad-range.toml", "[planner]\nelites = 80\n"),
            (
                "profiles/smoke.toml",
                "[train]\nenv_steps = 1000\n[run]\nseeds = 1\n",
            ),
        ] {
            let p = dir.path().join(path);
            std::fs::create_dir_all(p.parent().expect("parent")).expect("mkdir");
            std::fs::write(p, text).expect("write");
        }
        dir
    }

    fn sel(scene: &str, method: &str, overrides: &[&str]) -> Selection {
        Selection {
            scene: scene.into(),
            method: method.into(),
            profile: "smoke".into(),
            overrides: overrides.iter().map(|s| (*s).to_owned()).collect(),
        }
    }

    #[test]
    fn layers_apply_in_order() {
        let dir = root();
        let r = resolve(
            dir.path(),
            &sel(
                "cross-room",
                "ours",
                &[
                    "sac.batch_size=128",
                    "planner.imagination=latent",
                    "scene.obstacles=7",
                ],
            ),
        )
        .expect("valid");
        let c = &r.config;
        assert_eq!(c.scene.layout, Layout::CrossRoom);
        assert_eq!(c.scene.obstacles, 7);
        assert_eq!(c.method.kind, MethodKind::Ours);
        assert_eq!(c.train.env_steps, 1000);
        assert_eq!(c.run.seeds, 1);
        assert_eq!(c.sac.batch_size, 128);
        assert_eq!(c.planner.imagination, ImaginationMode::Latent);
        assert_eq!(c.sac.gamma, 0.99, "defaults survive");
        assert_eq!(r.sources.len(), 6);
        let text = r.to_toml();
        assert!(text.contains("batch_size = 128"), "{text}");
    }

    fn err(scene: &str, method: &str, overrides: &[&str]) -> String {
        let dir = root();
        let e = resolve(dir.path(), &sel(scene, method, overrides)).expect_err("must fail");
        let msg = e.to_string();
        assert_eq!(msg.lines().count(), 1, "one line: {msg}");
        msg
    }

    #[test]
    fn an_evaluation_variant_names_another_existing_method() {
        let dir = root();
        for (name, evaluates) in [("self", "self"), ("dangling", "nowhere"), ("fine", "ours")] {
            std::fs::write(
                dir.path().join(format!("methods/{name}.toml")),
                format!("[method]\nkind = \"ours\"\nevaluates = \"{evaluates}\"\n"),
            )
            .expect("write");
        }
        let sel = |method: &str| Selection {
            scene: "cross-room".into(),
            method: method.into(),
            profile: "smoke".into(),
            overrides: vec![],
        };
        let err = resolve(dir.path(), &sel("self"))
            .expect_err("refused")
            .to_string();
        assert!(err.contains("names the method itself"), "{err}");
        let err = resolve(dir.path(), &sel("dangling"))
            .expect_err("refused")
            .to_string();
        assert!(
            err.contains("method.evaluates") && err.contains("nowhere"),
            "{err}"
        );
        let ok = resolve(dir.path(), &sel("fine")).expect("resolves");
        assert_eq!(ok.config.method.evaluates.as_deref(), Some("ours"));
    }

    #[test]
    fn unknown_names_list_what_exists() {
        let m = err("no-such-scene", "ours", &[]);
        assert!(
            m.starts_with("unknown scene `no-such-scene` (available: broken, cross-room, typo)"),
            "{m}"
        );
        let m = err("cross-room", "../scenes/typo", &[]);
        assert!(m.starts_with("unknown method `../scenes/typo`"), "{m}");
    }

    #[test]
    fn misspelt_key_names_file_and_key() {
        let m = err("typo", "ours", &[]);
        assert!(m.contains("scenes/typo.toml"), "{m}");
        assert!(m.contains("`scene.obstacels`"), "{m}");
        assert!(m.contains("unknown field"), "{m}");
        let m = err("cross-room", "ours", &["sac.batch_sise=3"]);
        assert!(
            m.starts_with("--set sac.batch_sise=3: `sac.batch_sise`: unknown field"),
            "{m}"
        );
    }

    #[test]
    fn wrong_type_and_range_name_file_and_key() {
        let m = err("cross-room", "wrong-type", &[]);
        assert!(
            m.contains("methods/wrong-type.toml: `sac.batch_size`: invalid type"),
            "{m}"
        );
        let m = err("cross-room", "bad-range", &[]);
        assert!(
            m.contains(
                "methods/bad-range.toml: `planner.elites`: 80 is out of range: allowed [1, 50]"
            ),
            "{m}"
        );
        let m = err("cross-room", "ours", &["eval.action_repeat=0"]);
        assert!(
            m.contains("`eval.action_repeat`: 0 is out of range: allowed [1, 100]"),
            "{m}"
        );
        let m = err("cross-room", "ours", &["planner.candidates=5"]);
        assert!(
            m.starts_with("--set planner.candidates=5: `planner.elites`"),
            "{m}"
        );
    }

    #[test]
    fn a_profile_section_for_one_method_applies_after_the_profile() {
        let dir = root();
        let write = |text: &str| {
            std::fs::write(dir.path().join("profiles/smoke.toml"), text).expect("write")
        };
        write(
            "[sac]\nbatch_size = 64\n[methods.ours.sac]\nbatch_size = 32\n\
             [methods.wrong-type.train]\nenv_steps = 7\n",
        );
        let ours = resolve(dir.path(), &sel("cross-room", "ours", &[])).expect("valid");
        assert_eq!(ours.config.sac.batch_size, 32);
        assert!(
            ours.sources
                .last()
                .is_some_and(|s| s.ends_with("[methods.ours]")),
            "{:?}",
            ours.sources
        );
        let with_set = resolve(
            dir.path(),
            &sel("cross-room", "ours", &["sac.batch_size=16"]),
        )
        .expect("valid");
        assert_eq!(with_set.config.sac.batch_size, 16, "--set still wins");
        // Another method's section does not apply (nor get checked as ours).
        let bad_range = resolve(dir.path(), &sel("cross-room", "bad-range", &[]));
        assert!(bad_range.is_err(), "its own file is still out of range");
        write("[methods.ours-typo.sac]\nbatch_size = 32\n");
        let m = err_in(&dir, "cross-room", "ours");
        assert!(
            m.contains(
                "profiles/smoke.toml: `methods.ours-typo`: no method `ours-typo` (available: "
            ),
            "{m}"
        );
        write("[methods.ours.sac]\nbatch_sise = 32\n");
        let m = err_in(&dir, "cross-room", "ours");
        assert!(
            m.contains("profiles/smoke.toml [methods.ours]: `sac.batch_sise`: unknown field"),
            "{m}"
        );
        write("methods = 3\n");
        let m = err_in(&dir, "cross-room", "ours");
        assert!(m.contains("`methods`: expected tables"), "{m}");
    }

    fn err_in(dir: &tempfile::TempDir, scene: &str, method: &str) -> String {
        let e = resolve(dir.path(), &sel(scene, method, &[])).expect_err("must fail");
        e.to_string()
    }

    #[test]
    fn syntax_errors_give_the_line() {
        let m = err("broken", "ours", &[]);
        assert!(
            m.contains("scenes/broken.toml: invalid TOML at line 2"),
            "{m}"
        );
        let m = err("cross-room", "ours", &["no-equals-sign"]);
        assert!(m.contains("expected key=value"), "{m}");
        let m = err("cross-room", "ours", &["sac..x=1"]);
        assert!(m.contains("dotted path"), "{m}");
    }
}
