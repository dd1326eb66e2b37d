//! The `benthic` binary as a user runs it.

use std::process::Command;

fn benthic() -> Command {
    Command::new(env!("CARGO_BIN_EXE_benthic"))
}

#[test]
fn sim_json_has_the_documented_shape() {
    let out = benthic().args(["sim", "--json"]).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["scenario"], "case1");
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 12, "6 controllers x with/without correction");
    for r in runs {
        for k in [
            "rms_m",
            "max_m",
            "mean_sq_m2",
            "lat_rms_m",
            "lon_rms_m",
            "compute_total_s",
            "step_median_s",
            "step_p99_s",
        ] {
            assert!(
                r[k].as_f64().is_some_and(|x| x.is_finite() && x >= 0.0),
                "{k}: {}",
                r[k]
            );
        }
        assert_eq!(r["cycles"], 100);
        assert!(r["correction"].is_boolean());
        assert!(
            ["mpc", "mpc-kf", "mpc-akf", "mpc-akf-d", "nmpc", "nmpc-rti"]
                .contains(&r["controller"].as_str().unwrap())
        );
    }
}

#[test]
fn sim_table_and_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let out = benthic()
        .args([
            "sim",
            "--controller",
            "mpc-kf",
            "--correction-only",
            "--out",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("MPC+KF") && text.contains("rms_m"), "{text}");
    for f in [
        "mpc-kf-corr.csv",
        "trajectories.svg",
        "deviation.svg",
        "summary.json",
    ] {
        let p = dir.path().join(f);
        assert!(
            p.metadata().is_ok_and(|m| m.len() > 100),
            "{f} missing or empty"
        );
    }
    let csv = std::fs::read_to_string(dir.path().join("mpc-kf-corr.csv")).unwrap();
    assert_eq!(csv.lines().count(), 102, "header + cycles 0..=100");
    let svg = std::fs::read_to_string(dir.path().join("trajectories.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("polyline"));
}

#[test]
fn bad_scenario_file_names_file_field_and_range() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.toml");
    let text = include_str!("../../scenarios/case1.toml").replace("cycles = 100", "cycles = 0");
    std::fs::write(&p, text).unwrap();
    let out = benthic()
        .args(["sim", "--scenario"])
        .arg(&p)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.toml") && err.contains("cycles") && err.contains("1..=4000000"),
        "{err}"
    );
}

#[test]
fn unknown_controller_is_a_clear_error() {
    let out = benthic()
        .args(["sim", "--controller", "pid"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("pid") && err.contains("mpc-akf"), "{err}");
}

#[test]
fn qp_flag_selects_the_solver_with_the_same_result() {
    let run = |qp: &str| {
        let out = benthic()
            .args([
                "sim",
                "--controller",
                "mpc",
                "--correction-only",
                "--json",
                "--qp",
                qp,
            ])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v["runs"][0]["rms_m"].as_f64().unwrap()
    };
    let (dense, clarabel) = (run("dense"), run("clarabel"));
    // both solve the same QPs to ~1e-8: the same closed loop to the micrometre
    assert!((dense - clarabel).abs() < 1e-6, "{dense} vs {clarabel}");
    let out = benthic().args(["sim", "--qp", "osqp"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("osqp") && err.contains("clarabel, dense"),
        "{err}"
    );
}
