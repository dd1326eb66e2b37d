//! `benthic check-config` on the shipped example configs (pass, effective config printed) and on
//! broken ones in tests/data/config/ (fail non-zero with the expected file/field/range message).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn check(file: &Path, json: bool) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_benthic"));
    c.arg("check-config").arg(file);
    if json {
        c.arg("--json");
    }
    c.output().expect("runs")
}

fn examples() -> Vec<PathBuf> {
    let mut v = Vec::new();
    for dir in ["systemd", "config"] {
        for e in std::fs::read_dir(root().join(dir)).expect("dir") {
            let p = e.expect("entry").path();
            if p.extension().is_some_and(|x| x == "toml") {
                v.push(p);
            }
        }
    }
    v.sort();
    v
}

#[test]
fn every_example_config_passes_and_prints_its_effective_config() {
    let files = examples();
    assert!(files.len() >= 2, "{files:?}");
    for f in &files {
        let out = check(f, false);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{}: {stderr}", f.display());
        let toml_text = String::from_utf8_lossy(&out.stdout);
        let t: toml::Table = toml::from_str(&toml_text).expect("effective config is TOML");
        for section in [
            "calibration",
            "vehicle",
            "mission",
            "controller",
            "estimator",
            "safety",
            "can",
            "recording",
        ] {
            assert!(t.contains_key(section), "{}: no [{section}]", f.display());
        }
        let out = check(f, true);
        let j: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
        assert_eq!(j["config"], f.display().to_string());
    }
    // The production template: what the unit file expects.
    let out = check(&root().join("systemd/benthic.toml"), true);
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(j["can"]["iface"], "can0");
    assert_eq!(j["recording"]["dir"], "/var/lib/benthic/recordings");
    assert_eq!(j["safety"]["start"], "command");
    // The bench config resolves its files relative to itself.
    let out = check(&root().join("config/vcan-bench.toml"), true);
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(j["mission"]["period_s"], 0.1);
    assert_eq!(
        j["controller"]["mpc"]["np"], 30,
        "the 10 Hz scenario's own horizon"
    );
    assert!(
        j["calibration"]["source"]
            .as_str()
            .is_some_and(|s| s.ends_with("calibration/paper-2024.toml"))
    );
}

fn fails_with(name: &str, expected: &[&str]) {
    let f = root().join("tests/data/config").join(name);
    let out = check(&f, false);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{name}: {stderr}");
    assert!(out.stdout.is_empty(), "{name}: nothing on stdout");
    for e in expected {
        assert!(stderr.contains(e), "{name}: expected {e:?} in:\n{stderr}");
    }
    assert!(
        stderr.contains(&f.display().to_string()),
        "{name}: the file is named: {stderr}"
    );
}

#[test]
fn wrong_type_is_reported_with_the_field() {
    fails_with(
        "wrong-type.toml",
        &["safety.encoder_timeout_s: invalid type: string \"fast\", expected f64"],
    );
}

#[test]
fn out_of_range_names_the_allowed_range() {
    fails_with(
        "out-of-range.toml",
        &[
            "safety.encoder_timeout_s: safety.encoder_timeout_s = 50 is out of range; allowed 0.01..=10 s",
        ],
    );
}

#[test]
fn unknown_key_is_rejected() {
    fails_with(
        "unknown-key.toml",
        &["safety.timeout_s: unknown field `timeout_s`, expected one of"],
    );
}

#[test]
fn missing_calibration_file_is_reported() {
    fails_with(
        "missing-calibration.toml",
        &[
            "calibration: cannot read calibration file",
            "no-such-calibration.toml",
            "No such file",
        ],
    );
}

#[test]
fn every_problem_of_a_file_is_reported_not_just_the_first() {
    fails_with(
        "many-errors.toml",
        &[
            "9 problem(s)",
            "speed: unknown key `speed`",
            "controller.kind: unknown variant `pid`",
            "controller.mpc.np: mpc.np = 0 is out of range; allowed 1..=200",
            "controller.mpc.q: mpc.q[1] = -1 is out of range; allowed 0..=1e6",
            "safety.ins_timeout_s: invalid type",
            "safety.encoder_timeout_s: safety.encoder_timeout_s = 50 is out of range",
            "can.iface: iface = \"can bus\"",
            "recording.dir: dir = \"recordings\"",
            "recording.rotate_size_mb: rotate_size_mb = 0 is out of range; allowed 1..=65536 MB",
        ],
    );
}

#[test]
fn run_refuses_a_broken_config_before_touching_the_bus() {
    let f = root().join("tests/data/config/out-of-range.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_benthic"))
        .args(["run", "--config"])
        .arg(&f)
        .args(["--max-duration-s", "1"])
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("safety.encoder_timeout_s"), "{stderr}");
    // A flag overrides the file: the same file with a valid value from the command line passes
    // validation (it then fails only on the missing interface, after validation).
    let mut safety = tempfile::NamedTempFile::new().expect("temp");
    std::io::Write::write_all(&mut safety, b"encoder_timeout_s = 0.5\n").expect("write");
    let out = Command::new(env!("CARGO_BIN_EXE_benthic"))
        .args(["run", "--config"])
        .arg(&f)
        .arg("--safety")
        .arg(safety.path())
        .args(["--iface", "bad iface"])
        .output()
        .expect("runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("encoder_timeout_s"), "{stderr}");
    assert!(stderr.contains("can.iface"), "{stderr}");
}
