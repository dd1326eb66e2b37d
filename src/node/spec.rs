//! The one resolver of what a run drives. A scenario spec is a built-in name or else a file
//! (relative to the directory of whatever names it: the working directory for a flag, the
//! config file's directory for `[mission] scenario`); the files a scenario names (`terrain`,
//! `calibration`) are relative to the scenario file. Everything is read once into a [`Source`]
//! that carries the text, so a recipe (and so a recording) holds all its replay needs, and
//! `sim`, `run --config` and `replay` cannot load different scenarios from the same spec.

use crate::correction::{Calibration, CorrectionError};
use crate::scenario::{BUILTIN, Scenario, ScenarioError, embedded_terrain};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The embedded calibration's name.
pub const DEFAULT_CALIBRATION: &str = "paper-2024";

/// Reads text files (the real file system, or a map in tests). An error message names `what`
/// and the path, so that callers add only their context.
pub trait FileSource {
    fn read(&self, path: &Path, what: &'static str) -> Result<String, String>;
    /// Whether anything (a file, a directory, a dangling link) is at `path`.
    fn exists(&self, path: &Path) -> bool;
}

/// The real file system, with the config-size limit of `fsio`.
pub struct Fs;

impl FileSource for Fs {
    fn read(&self, path: &Path, what: &'static str) -> Result<String, String> {
        crate::fsio::read_text(path, what, crate::fsio::limit::CONFIG_BYTES)
            .map_err(|e| e.to_string())
    }

    fn exists(&self, path: &Path) -> bool {
        std::fs::symlink_metadata(path).is_ok()
    }
}

#[derive(Debug, Error)]
pub enum SpecError {
    #[error("scenario {spec:?} is not a built-in ({builtins}): {message}")]
    ScenarioFile {
        spec: String,
        builtins: String,
        message: String,
    },
    /// `message` (from the file source) names the path.
    #[error("{scenario}: {key} = {name:?}: {message}")]
    Named {
        scenario: String,
        key: &'static str,
        name: String,
        path: PathBuf,
        message: String,
    },
    /// `message` names the path.
    #[error("{message}")]
    CalibrationFile { path: PathBuf, message: String },
    #[error(
        "calibration {name:?} is not known; allowed \"{DEFAULT_CALIBRATION}\" or a file's text"
    )]
    UnknownCalibration { name: String },
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Calibration(#[from] CorrectionError),
}

/// Where a scenario or calibration came from, with everything needed to rebuild it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum Source {
    /// An embedded one, by name.
    Builtin(String),
    /// A file's full text and the name it was read under (for error messages); for a scenario,
    /// also the texts of the files it names (terrain, calibration), by the name it uses.
    Text {
        origin: String,
        text: String,
        #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
        files: BTreeMap<String, String>,
    },
}

/// The names of the built-in scenarios, comma-separated.
pub fn builtin_names() -> String {
    BUILTIN
        .iter()
        .map(|(n, _)| *n)
        .collect::<Vec<_>>()
        .join(", ")
}

/// Whether a scenario spec names a built-in (else it is a file path).
pub fn is_builtin_scenario(spec: &str) -> bool {
    BUILTIN.iter().any(|(n, _)| *n == spec)
}

/// An embedded terrain grid a scenario may name by its bare file name (`case2-terrain.asc`)
/// when no file of that name is beside it: a copy of a built-in scenario runs without its grid.
/// A name with a directory part never means an embedded grid.
fn embedded_terrain_named(name: &str) -> Option<&'static str> {
    (Path::new(name).components().count() == 1)
        .then(|| embedded_terrain(name))
        .flatten()
}

/// The keys of a scenario that name files, and their values (a text that is not TOML names
/// none: the scenario's own parse reports it).
fn named_files(text: &str) -> Vec<(&'static str, String)> {
    let Ok(t) = toml::from_str::<toml::Table>(text) else {
        return Vec::new();
    };
    ["terrain", "calibration"]
        .into_iter()
        .filter_map(|k| {
            t.get(k)
                .and_then(|v| v.as_str())
                .map(|v| (k, v.to_string()))
        })
        .collect()
}

/// The scenario a spec names: a built-in, or the file `base_dir/spec` with the files it names
/// (relative to its own directory; a terrain file not found there may be an embedded one).
pub fn scenario_source(
    spec: &str,
    base_dir: &Path,
    files: &dyn FileSource,
) -> Result<Source, SpecError> {
    if is_builtin_scenario(spec) {
        return Ok(Source::Builtin(spec.to_string()));
    }
    let path = base_dir.join(spec);
    let text = files
        .read(&path, "scenario")
        .map_err(|message| SpecError::ScenarioFile {
            spec: spec.to_string(),
            builtins: builtin_names(),
            message,
        })?;
    let origin = path.display().to_string();
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut named = BTreeMap::new();
    for (key, name) in named_files(&text) {
        let p = dir.join(&name);
        if key == "terrain" && !files.exists(&p) && embedded_terrain_named(&name).is_some() {
            tracing::warn!(
                scenario = %origin,
                terrain = %name,
                "no {name} beside the scenario: the embedded grid of that name is used"
            );
            continue;
        }
        match files.read(&p, key) {
            Ok(t) => {
                named.insert(name, t);
            }
            Err(message) => {
                return Err(SpecError::Named {
                    scenario: origin,
                    key,
                    name,
                    path: p,
                    message,
                });
            }
        }
    }
    Ok(Source::Text {
        origin,
        text,
        files: named,
    })
}

/// A calibration file (relative to `base_dir`), or the embedded one.
pub fn calibration_source(
    path: Option<&Path>,
    base_dir: &Path,
    files: &dyn FileSource,
) -> Result<Source, SpecError> {
    let Some(p) = path else {
        return Ok(Source::Builtin(DEFAULT_CALIBRATION.to_string()));
    };
    let p = base_dir.join(p);
    let text =
        files
            .read(&p, "calibration file")
            .map_err(|message| SpecError::CalibrationFile {
                path: p.clone(),
                message,
            })?;
    Ok(Source::Text {
        origin: p.display().to_string(),
        text,
        files: BTreeMap::new(),
    })
}

impl Source {
    /// The embedded text of a built-in scenario, or the file's text.
    fn text(&self) -> &str {
        match self {
            Source::Builtin(name) => BUILTIN
                .iter()
                .find(|(n, _)| n == name)
                .map_or("", |(_, t)| *t),
            Source::Text { text, .. } => text,
        }
    }

    /// SHA-256 (hex) of the text (a built-in scenario's embedded text) followed by each file
    /// it names (name, NUL, text; in name order), so that a changed terrain grid changes it too:
    /// for the effective config, logs and the reload check. `embedded` for the embedded
    /// calibration.
    pub fn sha256(&self) -> String {
        if matches!(self, Source::Builtin(_)) && self.text().is_empty() {
            return "embedded".to_string();
        }
        let mut h = Sha256::new();
        h.update(self.text().as_bytes());
        if let Source::Text { files, .. } = self {
            for (name, text) in files {
                h.update(name.as_bytes());
                h.update([0u8]);
                h.update(text.as_bytes());
            }
        }
        h.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }

    /// The scenario, from the stored texts only (no file is read).
    pub fn scenario(&self) -> Result<Scenario, ScenarioError> {
        match self {
            Source::Builtin(name) => Scenario::builtin(name),
            Source::Text {
                origin,
                text,
                files,
            } => Scenario::from_toml_str_with(text, origin, &|name| {
                files
                    .get(name)
                    .cloned()
                    .or_else(|| embedded_terrain_named(name).map(str::to_string))
                    .ok_or_else(|| {
                        "not read with the scenario (nor an embedded terrain file)".to_string()
                    })
            }),
        }
    }

    /// The calibration, from the stored text only.
    pub fn calibration(&self) -> Result<Calibration, SpecError> {
        match self {
            Source::Builtin(name) if name == DEFAULT_CALIBRATION => Ok(Calibration::paper_2024()),
            Source::Builtin(name) => Err(SpecError::UnknownCalibration { name: name.clone() }),
            Source::Text { origin, text, .. } => Ok(Calibration::from_toml_str(text, origin)?),
        }
    }

    /// The calibration a scenario source names (`calibration = "…"`), if it names one.
    pub fn named_calibration(&self) -> Option<Source> {
        let Source::Text {
            origin,
            text,
            files,
        } = self
        else {
            return None;
        };
        let (_, name) = named_files(text)
            .into_iter()
            .find(|(k, _)| *k == "calibration")?;
        let text = files.get(&name)?.clone();
        let dir = Path::new(origin).parent().unwrap_or(Path::new(""));
        Some(Source::Text {
            origin: dir.join(&name).display().to_string(),
            text,
            files: BTreeMap::new(),
        })
    }
}

/// The calibration a run uses: an explicit one (a flag, a config's `calibration`), else the
/// scenario's own, else the embedded paper-2024 calibration.
pub fn effective_calibration(explicit: Option<Source>, scenario: &Source) -> Source {
    explicit
        .or_else(|| scenario.named_calibration())
        .unwrap_or_else(|| Source::Builtin(DEFAULT_CALIBRATION.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Map(BTreeMap<PathBuf, String>);

    impl FileSource for Map {
        fn exists(&self, path: &Path) -> bool {
            self.0.contains_key(path)
        }

        fn read(&self, path: &Path, what: &'static str) -> Result<String, String> {
            self.0.get(path).cloned().ok_or_else(|| {
                format!(
                    "cannot read {what} {}: No such file or directory",
                    path.display()
                )
            })
        }
    }

    fn case1_text() -> &'static str {
        BUILTIN[0].1
    }

    #[test]
    fn built_in_names_win_and_anything_else_is_a_file_relative_to_the_base() {
        let none = Map(BTreeMap::new());
        assert_eq!(
            scenario_source("case1", Path::new("/x"), &none).expect("builtin"),
            Source::Builtin("case1".into())
        );
        let e = scenario_source("mine", Path::new("/x"), &none).expect_err("no file");
        let m = e.to_string();
        assert!(
            m.contains("\"mine\"") && m.contains("case1") && m.contains("No such"),
            "{m}"
        );
        let files = Map(BTreeMap::from([(
            PathBuf::from("/x/mine"),
            case1_text().into(),
        )]));
        let s = scenario_source("mine", Path::new("/x"), &files).expect("file");
        assert!(matches!(&s, Source::Text { origin, .. } if origin == "/x/mine"));
        assert_eq!(s.scenario().expect("parses").name, "case1");
    }

    #[test]
    fn named_files_are_read_beside_the_scenario_and_travel_with_it() {
        let grid = "ncols 4\nnrows 4\nxllcorner 0\nyllcorner 0\ncellsize 10\n0 0 0 0\n0 0 0 0\n0 0 0 0\n0 0 0 0\n";
        let cal = crate::correction::Calibration::paper_2024().to_toml_string();
        let text = format!(
            "terrain = \"grid.asc\"\ncalibration = \"cal.toml\"\n{}",
            case1_text()
        );
        let files = Map(BTreeMap::from([
            (PathBuf::from("/m/s/a.toml"), text),
            (PathBuf::from("/m/s/grid.asc"), grid.to_string()),
            (PathBuf::from("/m/s/cal.toml"), cal.clone()),
        ]));
        let s = scenario_source("s/a.toml", Path::new("/m"), &files).expect("resolves");
        // Rebuilt from the source alone: no file system behind it.
        let sc = s.scenario().expect("terrain from the source");
        assert_eq!(sc.terrain_file.as_deref(), Some("grid.asc"));
        let c = effective_calibration(None, &s);
        assert_eq!(
            c,
            Source::Text {
                origin: "/m/s/cal.toml".into(),
                text: cal,
                files: BTreeMap::new()
            }
        );
        assert!(c.calibration().is_ok());
        // An explicit calibration wins; without either, the embedded one.
        let explicit = Source::Builtin(DEFAULT_CALIBRATION.into());
        assert_eq!(effective_calibration(Some(explicit.clone()), &s), explicit);
        assert_eq!(
            effective_calibration(None, &Source::Builtin("case1".into())),
            explicit
        );
        // A recipe's JSON carries the named files.
        let back: Source =
            serde_json::from_str(&serde_json::to_string(&s).expect("json")).expect("parses");
        assert_eq!(back, s);
    }

    #[test]
    fn a_missing_named_file_is_an_error_naming_key_and_path() {
        let text = format!("terrain = \"nope.asc\"\n{}", case1_text());
        let files = Map(BTreeMap::from([(PathBuf::from("/m/a.toml"), text)]));
        let e = scenario_source("a.toml", Path::new("/m"), &files).expect_err("missing");
        let m = e.to_string();
        assert!(
            m.contains("terrain = \"nope.asc\"") && m.contains("/m/nope.asc"),
            "{m}"
        );
        // An embedded terrain name with no file of that name beside the scenario is the
        // embedded grid; with a directory part, or when a file is there but unreadable, never.
        let text = format!("terrain = \"case2-terrain.asc\"\n{}", case1_text());
        let files = Map(BTreeMap::from([(PathBuf::from("/m/a.toml"), text)]));
        let s = scenario_source("a.toml", Path::new("/m"), &files).expect("embedded");
        assert!(!s.scenario().expect("parses").obstacles.is_empty());
        let text = format!("terrain = \"typo/case2-terrain.asc\"\n{}", case1_text());
        let files = Map(BTreeMap::from([(PathBuf::from("/m/a.toml"), text)]));
        assert!(scenario_source("a.toml", Path::new("/m"), &files).is_err());
        struct Unreadable;
        impl FileSource for Unreadable {
            fn read(&self, path: &Path, what: &'static str) -> Result<String, String> {
                if path == Path::new("/m/a.toml") {
                    Ok(format!("terrain = \"case2-terrain.asc\"\n{}", BUILTIN[0].1))
                } else {
                    Err(format!("{what} {} is a directory", path.display()))
                }
            }
            fn exists(&self, _: &Path) -> bool {
                true
            }
        }
        let e = scenario_source("a.toml", Path::new("/m"), &Unreadable).expect_err("a directory");
        assert!(e.to_string().contains("is a directory"), "{e}");
    }

    #[test]
    fn an_old_recipe_source_without_files_still_parses() {
        let s: Source =
            serde_json::from_str(r#"{"text":{"origin":"a.toml","text":"x"}}"#).expect("old");
        assert!(matches!(s, Source::Text { files, .. } if files.is_empty()));
        assert!(Source::Builtin("nope".into()).calibration().is_err());
        assert_eq!(Source::Builtin("case1".into()).sha256().len(), 64);
        assert_eq!(
            Source::Builtin(DEFAULT_CALIBRATION.into()).sha256(),
            "embedded"
        );
        // A named file is part of the identity.
        let with = |grid: &str| Source::Text {
            origin: "a.toml".into(),
            text: "x".into(),
            files: BTreeMap::from([("g.asc".to_string(), grid.to_string())]),
        };
        assert_ne!(with("1").sha256(), with("2").sha256());
    }
}
