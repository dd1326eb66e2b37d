//! One resolver for scenarios and the files they name: a user's scenario in another directory,
//! naming its own terrain grid and calibration, works the same in `sim`, `sim --record` +
//! `replay` (with the directory gone) and a deployment config; and `sim --record` measures what
//! `sim` measures.

use benthic::correction::Calibration;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn benthic() -> Command {
    Command::new(env!("CARGO_BIN_EXE_benthic"))
}

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

fn ok(out: Output) -> String {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Case 2 as a user's files: `dir/missions/s.toml` naming `grid.asc` (the Case 2 terrain under
/// another name) and `cal.toml` (`calibration`, when given) beside it.
fn user_scenario(dir: &Path, calibration: Option<&Calibration>) -> PathBuf {
    let m = dir.join("missions");
    std::fs::create_dir_all(&m).unwrap();
    std::fs::copy(repo("tests/data/case2-terrain.asc"), m.join("grid.asc")).unwrap();
    let mut text = std::fs::read_to_string(repo("scenarios/case2.toml"))
        .unwrap()
        .replace("terrain = \"case2-terrain.asc\"", "terrain = \"grid.asc\"");
    assert!(text.contains("grid.asc"));
    if let Some(c) = calibration {
        std::fs::write(m.join("cal.toml"), c.to_toml_string()).unwrap();
        text = format!("calibration = \"cal.toml\"\n{text}");
    }
    let p = m.join("s.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn sim_json(args: &[&str], cwd: &Path) -> serde_json::Value {
    let out = benthic()
        .current_dir(cwd)
        .args([
            "sim",
            "--json",
            "--correction-only",
            "--controller",
            "mpc-kf",
        ])
        .args(args)
        .output()
        .unwrap();
    serde_json::from_str(&ok(out)).unwrap()
}

/// A calibration the controller would not believe by default: the paper's, tracks believed 8 %
/// slower.
fn slower() -> Calibration {
    let mut c = super::calibrate::scaled_paper(0.92);
    c.name = "slower".into();
    c
}

#[test]
fn a_user_scenario_elsewhere_finds_its_terrain_and_calibration_beside_it() {
    let dir = tempfile::tempdir().unwrap();
    let cwd = tempfile::tempdir().unwrap();
    let s = user_scenario(dir.path(), Some(&slower()));
    let spec = s.display().to_string();
    let own = sim_json(&["--scenario", &spec], cwd.path());
    let run = &own["runs"][0];
    // The terrain beside the scenario was read: the detour is driven around the mound.
    let clearance = run["min_clearance_m"].as_f64().expect("obstacles known");
    assert!(clearance >= 0.0, "{run}");
    // An explicit calibration wins over the scenario's; without the scenario's calibration the
    // run is Case 2's.
    let paper = repo("calibration/paper-2024.toml").display().to_string();
    let explicit = sim_json(&["--scenario", &spec, "--calibration", &paper], cwd.path());
    let builtin = sim_json(&["--scenario", "case2"], cwd.path());
    let rms = |v: &serde_json::Value| v["runs"][0]["rms_m"].as_f64().unwrap();
    assert_eq!(rms(&explicit), rms(&builtin), "same files, same run");
    assert_ne!(
        rms(&own),
        rms(&builtin),
        "the scenario's own calibration is used"
    );
    // A relative spec is relative to the working directory.
    let rel = sim_json(&["--scenario", "missions/s.toml"], dir.path());
    assert_eq!(rms(&rel), rms(&own));
}

#[test]
fn a_recording_carries_the_files_its_scenario_named_and_replays_without_them() {
    let dir = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    let s = user_scenario(dir.path(), Some(&slower()));
    let rec = out.path().join("r.mcap");
    ok(benthic()
        .current_dir(out.path())
        .args(["sim", "--scenario"])
        .arg(&s)
        .arg("--record")
        .arg(&rec)
        .output()
        .unwrap());
    // The scenario, its grid and its calibration are gone: the recipe holds their text.
    drop(dir);
    let text = ok(benthic()
        .current_dir(out.path())
        .arg("replay")
        .arg(&rec)
        .arg("--check")
        .output()
        .unwrap());
    assert!(text.contains("setpoints identical"), "{text}");
}

#[test]
fn a_missing_file_named_by_a_scenario_is_an_error_naming_key_and_path() {
    let dir = tempfile::tempdir().unwrap();
    let s = user_scenario(dir.path(), None);
    std::fs::remove_file(dir.path().join("missions/grid.asc")).unwrap();
    let out = benthic()
        .args(["sim", "--scenario"])
        .arg(&s)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("terrain = \"grid.asc\"") && err.contains("missions/grid.asc"),
        "{err}"
    );
    let out = benthic()
        .args(["sim", "--scenario", "no-such-scenario"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("case1") && err.contains("no-such-scenario"),
        "{err}"
    );
}

#[test]
fn a_deployment_config_resolves_the_scenario_files_as_sim_does() {
    let dir = tempfile::tempdir().unwrap();
    user_scenario(dir.path(), Some(&slower()));
    let cfg = dir.path().join("benthic.toml");
    std::fs::write(
        &cfg,
        "[mission]\nscenario = \"missions/s.toml\"\n[can]\niface = \"vcan0\"\n",
    )
    .unwrap();
    let v: serde_json::Value = serde_json::from_str(&ok(benthic()
        .arg("check-config")
        .arg(&cfg)
        .arg("--json")
        .output()
        .unwrap()))
    .unwrap();
    let cal = dir.path().join("missions/cal.toml").display().to_string();
    assert_eq!(v["calibration"]["source"], cal.as_str(), "{v}");
    assert_eq!(v["calibration"]["name"], "slower");
    assert_eq!(
        v["mission"]["scenario"],
        dir.path()
            .join("missions/s.toml")
            .display()
            .to_string()
            .as_str()
    );
}

#[test]
fn sim_record_measures_what_sim_measures() {
    // One controller, both loops: the paper loop and the frame loop through the CAN codec.
    for scenario in ["case1", "case2"] {
        let cwd = tempfile::tempdir().unwrap();
        let v = sim_json(&["--scenario", scenario], cwd.path());
        let direct = &v["runs"][0];
        let rec = cwd.path().join("x.mcap");
        let out = benthic()
            .current_dir(cwd.path())
            .args([
                "sim",
                "--json",
                "--controller",
                "mpc-kf",
                "--scenario",
                scenario,
            ])
            .arg("--record")
            .arg(&rec)
            .output()
            .unwrap();
        let r: serde_json::Value = serde_json::from_str(&ok(out)).unwrap();
        let (a, b) = (
            direct["max_m"].as_f64().unwrap(),
            r["tracking"]["max_m"].as_f64().unwrap(),
        );
        let (ra, rb) = (
            direct["rms_m"].as_f64().unwrap(),
            r["tracking"]["rms_m"].as_f64().unwrap(),
        );
        eprintln!("{scenario}: sim max {a:.4} rms {ra:.4}; sim --record max {b:.4} rms {rb:.4}");
        assert_eq!(r["controller"], "mpc-kf");
        assert_eq!(r["final_mode"], "done", "{r}");
        assert!((a - b).abs() <= 0.01 * a, "{scenario} max: {a} vs {b}");
        assert!((ra - rb).abs() <= 0.01 * ra, "{scenario} rms: {ra} vs {rb}");
    }
    let out = benthic()
        .args([
            "sim",
            "--controller",
            "paper",
            "--record",
            "/nonexistent/x.mcap",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("one --controller"),
        "{err}"
    );
}

#[test]
fn options_a_command_would_ignore_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("r.mcap");
    // --out is `sim`'s tables; a recording has every cycle.
    let out = benthic()
        .args(["sim", "--out"])
        .arg(dir.path().join("o"))
        .arg("--record")
        .arg(&rec)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--out"), "{err}");
    assert!(!rec.exists());
    ok(benthic()
        .args(["sim", "--record"])
        .arg(&rec)
        .output()
        .unwrap());
    // An MCAP recording carries its recipe: the candump-only options are refused by name.
    let out = benthic()
        .arg("replay")
        .arg(&rec)
        .args(["--controller", "mpc", "--seed", "5", "--check"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--controller, --seed") && err.contains("recipe"),
        "{err}"
    );
    // A recording that cannot be created says so once.
    let out = benthic()
        .args(["sim", "--record"])
        .arg(dir.path().join("no/such/dir/x.mcap"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert_eq!(err.matches("No such file").count(), 1, "{err}");
}
