//! The command path's keys and state as a user meets them: `benthic keygen`, the owner-only
//! rule in `check-config` and `run`, a damaged freshness state, `benthic command`'s bad flags.

use std::os::unix::fs::PermissionsExt;
use std::process::{Command, Output};

fn benthic() -> Command {
    Command::new(env!("CARGO_BIN_EXE_benthic"))
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn mode(p: &std::path::Path) -> u32 {
    std::fs::metadata(p).expect("meta").permissions().mode() & 0o777
}

#[test]
fn keygen_writes_owner_only_keys_refuses_to_clobber_and_rolls_over() {
    let dir = tempfile::tempdir().expect("tempdir");
    let key = dir.path().join("command.key");
    let out = benthic().arg("keygen").arg(&key).output().expect("runs");
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(mode(&key), 0o600);
    let first = std::fs::read_to_string(&key).expect("key");
    assert!(first.contains("current = \""), "{first}");
    assert!(!first.contains("previous"), "{first}");
    let again = benthic().arg("keygen").arg(&key).output().expect("runs");
    assert_eq!(again.status.code(), Some(2));
    assert!(
        stderr(&again).contains("already exists"),
        "{}",
        stderr(&again)
    );
    assert_eq!(
        std::fs::read_to_string(&key).expect("key"),
        first,
        "untouched"
    );
    let roll = benthic()
        .args(["keygen", "--rollover"])
        .arg(&key)
        .output()
        .expect("runs");
    assert!(roll.status.success(), "{}", stderr(&roll));
    let rolled = std::fs::read_to_string(&key).expect("key");
    let current = |t: &str, k: &str| {
        t.lines()
            .find(|l| l.starts_with(k))
            .map(|l| l.split('"').nth(1).unwrap_or("").to_string())
    };
    assert_eq!(current(&rolled, "previous"), current(&first, "current"));
    assert_ne!(current(&rolled, "current"), current(&first, "current"));
    assert_eq!(mode(&key), 0o600);
}

#[test]
fn a_key_readable_by_others_is_refused_by_check_config_run_and_command() {
    let dir = tempfile::tempdir().expect("tempdir");
    let key = dir.path().join("command.key");
    assert!(
        benthic()
            .arg("keygen")
            .arg(&key)
            .status()
            .expect("runs")
            .success()
    );
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).expect("chmod");
    let cfg = dir.path().join("benthic.toml");
    std::fs::write(
        &cfg,
        format!(
            "[security]\ncommand_key = \"command.key\"\nstate_dir = \"{}\"\n",
            dir.path().display()
        ),
    )
    .expect("config");
    let check = benthic()
        .arg("check-config")
        .arg(&cfg)
        .output()
        .expect("runs");
    assert_eq!(check.status.code(), Some(2), "{}", stderr(&check));
    assert!(stderr(&check).contains("mode 0644"), "{}", stderr(&check));
    assert!(
        stderr(&check).contains("security.command_key"),
        "{}",
        stderr(&check)
    );
    // `run` refuses before it touches the bus (the interface does not exist here)
    let run = benthic()
        .args(["run", "--iface", "vcan-none", "--config"])
        .arg(&cfg)
        .output()
        .expect("runs");
    assert_eq!(run.status.code(), Some(2), "{}", stderr(&run));
    assert!(stderr(&run).contains("chmod 600"), "{}", stderr(&run));
    let send = benthic()
        .args(["command", "track", "--iface", "vcan-none", "--key"])
        .arg(&key)
        .arg("--state")
        .arg(dir.path().join("s.json"))
        .output()
        .expect("runs");
    assert_eq!(send.status.code(), Some(2));
    assert!(stderr(&send).contains("mode 0644"), "{}", stderr(&send));
    // owner-only again: check-config names the key by id
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).expect("chmod");
    let check = benthic()
        .arg("check-config")
        .arg(&cfg)
        .output()
        .expect("runs");
    assert!(check.status.success(), "{}", stderr(&check));
    assert!(stderr(&check).contains("command key"), "{}", stderr(&check));
}

#[test]
fn a_damaged_freshness_state_stops_run_and_bad_command_flags_are_named() {
    let dir = tempfile::tempdir().expect("tempdir");
    let key = dir.path().join("command.key");
    assert!(
        benthic()
            .arg("keygen")
            .arg(&key)
            .status()
            .expect("runs")
            .success()
    );
    std::fs::write(
        dir.path().join("command-freshness.json"),
        "{\"ceiling\": \"x\"}",
    )
    .expect("state");
    let run = benthic()
        .args(["run", "--iface", "vcan-none", "--command-key"])
        .arg(&key)
        .arg("--state-dir")
        .arg(dir.path())
        .output()
        .expect("runs");
    assert_eq!(run.status.code(), Some(2), "{}", stderr(&run));
    assert!(stderr(&run).contains("is damaged"), "{}", stderr(&run));
    for (flag, value, want) in [
        (
            "--count",
            "0",
            "--count = 0 is out of range; allowed 1..=100000",
        ),
        (
            "--interval-ms",
            "70000",
            "--interval-ms = 70000 is out of range",
        ),
    ] {
        let out = benthic()
            .args(["command", "estop", "--iface", "vcan0", "--key"])
            .arg(&key)
            .arg("--state")
            .arg(dir.path().join("s.json"))
            .args([flag, value])
            .output()
            .expect("runs");
        assert_eq!(out.status.code(), Some(2));
        assert!(stderr(&out).contains(want), "{}", stderr(&out));
    }
    let bad_key = dir.path().join("bad.key");
    std::fs::write(&bad_key, "current = \"00112233\"\n").expect("key");
    std::fs::set_permissions(&bad_key, std::fs::Permissions::from_mode(0o600)).expect("chmod");
    let out = benthic()
        .args(["command", "estop", "--iface", "vcan0", "--key"])
        .arg(&bad_key)
        .arg("--state")
        .arg(dir.path().join("s.json"))
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("current = 8 characters"),
        "{}",
        stderr(&out)
    );
}
