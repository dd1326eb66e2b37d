//! The systemd files: `systemd-analyze verify` is clean on systemd/benthic.service, its
//! `systemd-analyze security` exposure is measured (offline), and the network file sets what the
//! bus needs. `verify` needs ExecStart's binary to exist, so it checks a copy in a temp dir with
//! ExecStart pointed at the binary under test (the only line changed).

use std::path::PathBuf;
use std::process::Command;

fn unit_text() -> String {
    std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("systemd/benthic.service"),
    )
    .expect("unit file")
}

/// `systemd-analyze`; missing, the test FAILS unless `BENTHIC_SKIP_SYSTEMD=1` asks for the
/// skip (scripts/test-all.sh installs the `systemd` package when it is missing).
fn analyze() -> Option<Command> {
    let found = Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if found {
        return Some(Command::new("systemd-analyze"));
    }
    if std::env::var("BENTHIC_SKIP_SYSTEMD").as_deref() != Ok("1") {
        panic!(
            "systemd-analyze is missing: install the `systemd` package (scripts/test-all.sh \
             does), or set BENTHIC_SKIP_SYSTEMD=1 to skip these checks on purpose"
        );
    }
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "\n*** systemd checks SKIPPED on purpose (BENTHIC_SKIP_SYSTEMD=1) ***\n"
    );
    None
}

fn unit_copy() -> (tempfile::TempDir, PathBuf) {
    let text = unit_text();
    let exec = "ExecStart=/usr/local/bin/benthic ";
    assert_eq!(
        text.matches(exec).count(),
        1,
        "one ExecStart of the installed path"
    );
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("benthic.service");
    std::fs::write(
        &p,
        text.replace(
            exec,
            &format!("ExecStart={} ", env!("CARGO_BIN_EXE_benthic")),
        ),
    )
    .expect("write");
    (dir, p)
}

#[test]
fn systemd_analyze_verify_is_clean() {
    let Some(mut c) = analyze() else { return };
    let (_dir, unit) = unit_copy();
    let out = c.arg("verify").arg(&unit).output().expect("runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "verify failed:\n{stdout}{stderr}");
    assert!(
        stderr.trim().is_empty() && stdout.trim().is_empty(),
        "verify is not clean:\n{stdout}{stderr}"
    );
}

#[test]
fn security_exposure_is_low() {
    let Some(mut c) = analyze() else { return };
    let (_dir, unit) = unit_copy();
    let out = c
        .args(["security", "--offline=yes"])
        .arg(&unit)
        .output()
        .expect("runs");
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .find(|l| l.contains("Overall exposure level"))
        .unwrap_or_else(|| panic!("no exposure line:\n{text}"));
    let score: f64 = line
        .split(':')
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("cannot read {line:?}"));
    eprintln!("systemd-analyze security --offline=yes: {}", line.trim());
    // docs/deployment.md: 1.1 with systemd 252. The score has one decimal; dropping any one of
    // ProtectHome, PrivateDevices, ProtectKernelTunables, IPAddressDeny, ProtectProc or
    // SystemCallArchitectures makes it 1.2, RestrictNamespaces 1.8.
    assert!(
        score <= 1.1,
        "exposure {score} (docs/deployment.md quotes 1.1)"
    );
    // What is left open is exactly what docs/deployment.md lists as open on purpose (a setting
    // whose removal keeps the rounded score, e.g. ProtectClock, shows up here).
    let mut open: Vec<&str> = text
        .lines()
        .filter_map(|l| l.trim_start().strip_prefix('✗'))
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    open.sort_unstable();
    let mut expected = [
        "RootDirectory=/RootImage=",
        "RestrictAddressFamilies=~AF_NETLINK",
        "RestrictAddressFamilies=~AF_UNIX",
        "RestrictAddressFamilies=~…",
        "PrivateNetwork=",
        "PrivateUsers=",
        "DeviceAllow=",
        "UMask=",
    ];
    expected.sort_unstable();
    assert_eq!(
        open, expected,
        "the settings left open differ from docs/deployment.md:\n{text}"
    );
}

#[test]
fn the_unit_has_what_the_issue_lists() {
    let t = unit_text();
    for line in [
        "Type=notify",
        "WatchdogSec=3s",
        "Restart=on-failure",
        "StartLimitBurst=5",
        "User=benthic",
        "StateDirectory=benthic benthic/recordings",
        "ConfigurationDirectory=benthic",
        "ExecReload=/bin/kill -HUP $MAINPID",
        "NoNewPrivileges=yes",
        "ProtectSystem=strict",
        "ProtectHome=yes",
        "PrivateTmp=yes",
        "PrivateDevices=yes",
        "RestrictAddressFamilies=AF_CAN AF_NETLINK AF_UNIX",
        "CapabilityBoundingSet=\n",
        "SystemCallFilter=@system-service",
        "MemoryDenyWriteExecute=yes",
        "LockPersonality=yes",
        "CPUSchedulingPolicy=fifo",
    ] {
        assert!(t.contains(line), "missing {line:?}");
    }
    let net = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("systemd/80-can0.network"),
    )
    .expect("network file");
    for line in ["Name=can0", "[CAN]", "BitRate=500K", "RestartSec=100ms"] {
        assert!(net.contains(line), "80-can0.network lacks {line:?}");
    }
}
