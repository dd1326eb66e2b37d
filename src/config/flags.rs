//! The command-line flags of `benthic run` as [`Overrides`] of the config file: what a flag sets
//! wins over the file. Paths are made absolute against the working directory (the file's own
//! relative paths are taken from its directory).

use super::Overrides;
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum FlagError {
    #[error("{flag} = {value} is too large; allowed 0..=9223372036854775807")]
    TooLarge { flag: &'static str, value: u64 },
    #[error("--safety {path}: {message}")]
    Safety { path: String, message: String },
}

/// The flags of `run` that a config file also sets (`None`/`false`: not given).
#[derive(Debug, Clone, Default)]
pub struct RunFlags {
    pub iface: Option<String>,
    pub scenario: Option<String>,
    pub period_ms: Option<u64>,
    pub start: Option<crate::node::mission::StartMode>,
    pub seed: Option<u64>,
    pub calibration: Option<PathBuf>,
    pub no_correction: bool,
    pub controller: Option<crate::supervisor::ControllerChoice>,
    /// `--safety FILE`: its text, laid over `[safety]`.
    pub safety: Option<(PathBuf, String)>,
    pub auto_start: bool,
    pub link_timeout_s: Option<f64>,
    pub command_key: Option<PathBuf>,
    pub state_dir: Option<PathBuf>,
}

fn int(flag: &'static str, v: u64) -> Result<i64, FlagError> {
    i64::try_from(v).map_err(|_| FlagError::TooLarge { flag, value: v })
}

impl RunFlags {
    pub fn overrides(&self, cwd: &Path) -> Result<Overrides, FlagError> {
        let abs = |p: &Path| cwd.join(p).display().to_string();
        let mut o = Overrides::default();
        if let Some(i) = &self.iface {
            o.set("can.iface", i.as_str());
        }
        if let Some(s) = &self.scenario {
            // The one rule (`node::spec`): a built-in name stays a name, anything else is a
            // file, relative to the working directory.
            if crate::node::spec::is_builtin_scenario(s) {
                o.set("mission.scenario", s.as_str());
            } else {
                o.set("mission.scenario", abs(Path::new(s)));
            }
        }
        if let Some(ms) = self.period_ms {
            o.set("mission.period_ms", int("--period-ms", ms)?);
        }
        if let Some(st) = self.start {
            o.set("mission.start", st.as_str());
        }
        if let Some(seed) = self.seed {
            o.set("mission.seed", int("--seed", seed)?);
        }
        if let Some(c) = &self.calibration {
            o.set("calibration", abs(c));
        }
        if self.no_correction {
            o.set("controller.correction", false);
        }
        if let Some(c) = self.controller {
            o.set("controller.kind", c.as_str());
        }
        if let Some((path, text)) = &self.safety {
            let table: toml::Table = toml::from_str(text).map_err(|e| FlagError::Safety {
                path: path.display().to_string(),
                message: e.to_string().trim().to_string(),
            })?;
            o.set_table("safety", table);
        }
        if self.auto_start {
            o.set("safety.start", "auto");
        }
        if let Some(t) = self.link_timeout_s {
            o.set("safety.link_timeout_s", t);
        }
        if let Some(k) = &self.command_key {
            o.set("security.command_key", abs(k));
        }
        if let Some(d) = &self.state_dir {
            o.set("security.state_dir", abs(d));
        }
        Ok(o)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::DeployConfig;

    #[test]
    fn flags_override_the_file_and_paths_become_absolute() {
        let flags = RunFlags {
            iface: Some("vcan5".into()),
            scenario: Some("missions/m.toml".into()),
            period_ms: Some(100),
            controller: Some(crate::supervisor::ControllerChoice::MpcAkf),
            safety: Some(("s.toml".into(), "encoder_timeout_s = 0.5\n".into())),
            auto_start: true,
            no_correction: true,
            ..RunFlags::default()
        };
        let o = flags.overrides(Path::new("/home/op")).expect("valid");
        let get = |k: &str| o.0.iter().find(|(p, _)| p == k).map(|(_, v)| v.clone());
        assert_eq!(
            get("mission.scenario")
                .and_then(|v| v.as_str().map(String::from))
                .as_deref(),
            Some("/home/op/missions/m.toml")
        );
        assert_eq!(
            get("mission.period_ms").and_then(|v| v.as_integer()),
            Some(100)
        );
        let c = DeployConfig::from_toml_str(
            "[can]\niface = \"can0\"\n[safety]\nencoder_timeout_s = 9.0\nstart = \"command\"\n",
            "x.toml",
            Path::new("/"),
            &crate::config::Fs,
            &RunFlags {
                scenario: None,
                ..flags.clone()
            }
            .overrides(Path::new("/"))
            .expect("valid"),
        )
        .expect("valid");
        assert_eq!(c.can.iface, "vcan5");
        assert_eq!(c.safety.encoder_timeout_s, 0.5, "--safety beats [safety]");
        assert_eq!(
            c.safety.start,
            crate::safety::StartPolicy::Auto,
            "--auto-start beats both"
        );
        assert!(!c.controller.correction);
        assert_eq!(
            c.controller.kind,
            crate::supervisor::ControllerChoice::MpcAkf
        );
        assert_eq!(
            RunFlags {
                scenario: Some("case2".into()),
                ..RunFlags::default()
            }
            .overrides(Path::new("/"))
            .expect("valid")
            .0[0]
                .1
                .as_str(),
            Some("case2"),
            "a built-in name stays a name"
        );
    }
}
