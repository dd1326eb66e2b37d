//! libFuzzer target: the deployment config (`benthic.toml`, parsed then validated, with the
//! files it names served from memory) and the route files (TOML lawnmower spec, CSV waypoints).
//! The first byte picks the parser.
#![no_main]

use benthic::config::{DeployConfig, FileSource, Overrides};
use benthic::model::Pose;
use benthic::route::lawnmower::{route_from_csv_str, route_from_toml_str};
use libfuzzer_sys::fuzz_target;
use std::path::Path;

/// Any file the config refers to: the embedded calibration for `*.toml`, garbage otherwise.
struct Files;

impl FileSource for Files {
    fn read(&self, path: &Path, what: &'static str) -> Result<String, String> {
        match path.extension().and_then(|e| e.to_str()) {
            Some("toml") => Ok(include_str!("../../calibration/paper-2024.toml").to_string()),
            Some("csv") => Ok("x_m,y_m\n0,0\n10,0\n10,5\n".to_string()),
            _ => Err(format!(
                "cannot read {what} {}: no such file",
                path.display()
            )),
        }
    }

    fn exists(&self, path: &Path) -> bool {
        matches!(
            path.extension().and_then(|e| e.to_str()),
            Some("toml" | "csv")
        )
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&which, rest)) = data.split_first() else {
        return;
    };
    let text = String::from_utf8_lossy(rest);
    match which % 3 {
        0 => drop(DeployConfig::from_toml_str(
            &text,
            "fuzz.toml",
            Path::new("/etc/benthic"),
            &Files,
            &Overrides::default(),
        )),
        1 => drop(route_from_toml_str(&text, "fuzz.toml")),
        _ => drop(route_from_csv_str(&text, "fuzz.csv", Pose::default())),
    }
});
