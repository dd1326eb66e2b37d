//! The config sections benthic.toml adds on top of the modules' own types: `[vehicle]` name,
//! `[mission]`, `[controller]`, `[can]` and `[recording]`, each with defaults and a validation
//! that names the field, its value and the allowed range.

use crate::node::mission::StartMode;
use crate::supervisor::ControllerChoice;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A bad value in one of these sections.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{field} = {value} is out of range; allowed {allowed}")]
pub struct FieldError {
    pub field: &'static str,
    pub value: String,
    pub allowed: &'static str,
}

fn bad(field: &'static str, value: impl std::fmt::Display, allowed: &'static str) -> FieldError {
    FieldError {
        field,
        value: value.to_string(),
        allowed,
    }
}

/// `[vehicle]` keys that are not vehicle geometry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleIdentity {
    /// Shown in STATUS= and the logs.
    pub name: String,
}

impl Default for VehicleIdentity {
    fn default() -> Self {
        Self {
            name: "benthic".into(),
        }
    }
}

impl VehicleIdentity {
    pub fn validate(&self) -> Result<(), FieldError> {
        let ok = (1..=64).contains(&self.name.len())
            && self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
        if ok {
            Ok(())
        } else {
            Err(bad(
                "name",
                format!("{:?}", self.name),
                "1..=64 characters of A-Z a-z 0-9 - _ .",
            ))
        }
    }
}

/// `[mission]`: what to drive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionSection {
    /// A scenario TOML file (relative to the config file) or a built-in name (`case1`).
    pub scenario: String,
    /// Control period override in ms (default: the scenario's `period_s`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub period_ms: Option<u64>,
    pub start: StartMode,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
}

impl Default for MissionSection {
    fn default() -> Self {
        Self {
            scenario: "case1".into(),
            period_ms: None,
            start: StartMode::Flying,
            seed: None,
        }
    }
}

impl MissionSection {
    pub fn validate(&self) -> Result<(), FieldError> {
        if self.scenario.is_empty() {
            return Err(bad(
                "scenario",
                "\"\"",
                "a scenario file or a built-in name",
            ));
        }
        if let Some(p) = self.period_ms
            && !(10..=10_000).contains(&p)
        {
            return Err(bad("period_ms", p, "10..=10000 ms"));
        }
        Ok(())
    }
}

/// `[controller]` (its `[controller.mpc]` / `[controller.nmpc]` tables are the modules' own).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerSection {
    pub kind: ControllerChoice,
    /// The drive-wheel speed correction through the calibration.
    pub correction: bool,
    /// Fraction of the control period by which the setpoint must be on the bus.
    pub deadline_fraction: f64,
}

impl Default for ControllerSection {
    fn default() -> Self {
        Self {
            kind: ControllerChoice::MpcKf,
            correction: true,
            deadline_fraction: 0.8,
        }
    }
}

impl ControllerSection {
    pub fn validate(&self) -> Result<(), FieldError> {
        let d = self.deadline_fraction;
        if !(d.is_finite() && (0.05..=1.0).contains(&d)) {
            return Err(bad("deadline_fraction", d, "0.05..=1.0"));
        }
        Ok(())
    }
}

/// `[can]`: the interface and the contract. The ids are the DBC's: a vehicle with another id
/// plan ships its own DBC (`dbc = "…"`), checked against benthic's contract at start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CanSection {
    pub iface: String,
    /// DBC file (relative to the config file); default the embedded `can_dbc/benthic.dbc`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dbc: Option<String>,
    /// Frames held while the socket's send buffer is full.
    pub tx_queue: usize,
    /// First re-open delay after a link failure, doubling up to `reopen_max_ms`.
    pub reopen_min_ms: u64,
    pub reopen_max_ms: u64,
}

impl Default for CanSection {
    fn default() -> Self {
        Self {
            iface: "can0".into(),
            dbc: None,
            tx_queue: 32,
            reopen_min_ms: 20,
            reopen_max_ms: 500,
        }
    }
}

impl CanSection {
    pub fn validate(&self) -> Result<(), FieldError> {
        if crate::wire::bus::check_iface(&self.iface).is_err() {
            return Err(bad(
                "iface",
                format!("{:?}", self.iface),
                "an interface name of 1..=15 characters, e.g. can0 or vcan0",
            ));
        }
        if !(1..=4096).contains(&self.tx_queue) {
            return Err(bad("tx_queue", self.tx_queue, "1..=4096 frames"));
        }
        if !(1..=10_000).contains(&self.reopen_min_ms) {
            return Err(bad("reopen_min_ms", self.reopen_min_ms, "1..=10000 ms"));
        }
        if !(self.reopen_min_ms..=60_000).contains(&self.reopen_max_ms) {
            return Err(bad(
                "reopen_max_ms",
                self.reopen_max_ms,
                "reopen_min_ms..=60000 ms",
            ));
        }
        Ok(())
    }
}

/// `[recording]`: where MCAP recordings go and how they rotate. Parsed and validated here and
/// handed on; the recorder itself consumes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordingConfig {
    pub enabled: bool,
    /// Absolute directory (the unit's `StateDirectory=`: /var/lib/benthic/recordings).
    pub dir: String,
    /// Start a new file when the current one reaches this size.
    pub rotate_size_mb: u64,
    /// Start a new file after this long (0 = only by size).
    pub rotate_interval_s: u64,
    /// Oldest files are deleted beyond this many (0 = keep all).
    pub keep_files: u32,
}

impl Default for RecordingConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            dir: "/var/lib/benthic/recordings".into(),
            rotate_size_mb: 512,
            rotate_interval_s: 3600,
            keep_files: 48,
        }
    }
}

impl RecordingConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        if !self.dir.starts_with('/') {
            return Err(bad(
                "dir",
                format!("{:?}", self.dir),
                "an absolute path (e.g. /var/lib/benthic/recordings)",
            ));
        }
        if !(1..=65_536).contains(&self.rotate_size_mb) {
            return Err(bad("rotate_size_mb", self.rotate_size_mb, "1..=65536 MB"));
        }
        if self.rotate_interval_s != 0 && !(60..=604_800).contains(&self.rotate_interval_s) {
            return Err(bad(
                "rotate_interval_s",
                self.rotate_interval_s,
                "0 (off) or 60..=604800 s",
            ));
        }
        if self.keep_files > 100_000 {
            return Err(bad("keep_files", self.keep_files, "0 (all)..=100000"));
        }
        Ok(())
    }
}

/// `[security]`: the surface-command key ring and where the command freshness is kept.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SecuritySection {
    /// The key file (owner-only; relative to the config file). Unset: the systemd credential
    /// `command-key` (`LoadCredential=`) when the unit passes one, else no key: only EStop is
    /// honoured.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub command_key: Option<String>,
    /// Absolute directory of `command-freshness.json` (the unit's `StateDirectory=`).
    pub state_dir: String,
}

impl Default for SecuritySection {
    fn default() -> Self {
        Self {
            command_key: None,
            state_dir: "/var/lib/benthic".into(),
        }
    }
}

impl SecuritySection {
    pub fn validate(&self) -> Result<(), FieldError> {
        if !self.state_dir.starts_with('/') {
            return Err(bad(
                "state_dir",
                format!("{:?}", self.state_dir),
                "an absolute path (e.g. /var/lib/benthic)",
            ));
        }
        if self.command_key.as_deref() == Some("") {
            return Err(bad("command_key", "\"\"", "a key file path"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_name_their_range() {
        assert!(VehicleIdentity::default().validate().is_ok());
        assert!(MissionSection::default().validate().is_ok());
        assert!(ControllerSection::default().validate().is_ok());
        assert!(CanSection::default().validate().is_ok());
        assert!(RecordingConfig::default().validate().is_ok());
        assert!(SecuritySection::default().validate().is_ok());
        let e = SecuritySection {
            state_dir: "state".into(),
            ..SecuritySection::default()
        }
        .validate()
        .expect_err("relative");
        assert_eq!(
            e.to_string(),
            "state_dir = \"state\" is out of range; allowed an absolute path (e.g. /var/lib/benthic)"
        );
        let e = CanSection {
            reopen_max_ms: 5,
            ..CanSection::default()
        }
        .validate()
        .expect_err("max < min");
        assert_eq!(
            e.to_string(),
            "reopen_max_ms = 5 is out of range; allowed reopen_min_ms..=60000 ms"
        );
        let e = RecordingConfig {
            dir: "rec".into(),
            ..RecordingConfig::default()
        }
        .validate()
        .expect_err("relative");
        assert!(e.to_string().contains("absolute path"), "{e}");
        let e = toml::from_str::<MissionSection>("start = \"sideways\"").expect_err("start");
        assert!(
            e.to_string().contains("flying") && e.to_string().contains("rest"),
            "{e}"
        );
    }
}
