//! Damaged and stale recordings: a flipped bit anywhere in a finished MCAP file makes
//! `replay --check` fail with the damage and its offset (never exit 0), `--recover` keeps what
//! verifies and never replaces a file without `--force`, and stale parts an older run left under
//! the same names are not read as part of a new run.

use super::record::benthic;
use std::path::Path;

fn p(path: &Path) -> &str {
    path.to_str().expect("UTF-8 path")
}

fn record(path: &Path, extra: &[&str]) {
    let out = benthic()
        .args(["sim", "--record", p(path)])
        .args(extra)
        .output()
        .expect("sim runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// (opcode, offset, total length) of every top-level record after the magic.
fn records(buf: &[u8]) -> Vec<(u8, usize, usize)> {
    let mut out = Vec::new();
    let mut off = 8;
    while off + 9 <= buf.len() {
        let len = u64::from_le_bytes(buf[off + 1..off + 9].try_into().expect("8 bytes")) as usize;
        if off + 9 + len > buf.len() {
            break;
        }
        out.push((buf[off], off, 9 + len));
        off += 9 + len;
    }
    out
}

fn check(path: &Path) -> (Option<i32>, String) {
    let out = benthic()
        .args(["replay", p(path), "--check"])
        .output()
        .expect("replay runs");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn no_single_bit_flip_in_a_finished_recording_passes_replay_check() {
    let dir = tempfile::tempdir().expect("tempdir");
    let good = dir.path().join("good.mcap");
    record(&good, &[]);
    let buf = std::fs::read(&good).expect("read");
    assert_eq!(check(&good).0, Some(0), "the undamaged file checks");
    let recs = records(&buf);
    let chunks: Vec<_> = recs.iter().filter(|r| r.0 == 0x06).collect();
    assert!(chunks.len() >= 10, "{} chunks", chunks.len());
    // 40 flips spread over the chunks (header fields and compressed data alike), then one in
    // every other kind of record and in both magics.
    let mut flips: Vec<(usize, u8)> = (0..40)
        .map(|i| {
            let (_, off, len) = *chunks[i * chunks.len() / 40];
            (off + 9 + (i * 7919) % (len - 9), 1u8 << (i % 8))
        })
        .collect();
    for &(op, off, len) in &recs {
        if op != 0x06 && op != 0x05 {
            flips.push((off + len / 2, 0x10));
        }
    }
    flips.push((3, 0x01));
    flips.push((buf.len() - 2, 0x01));
    let bad = dir.path().join("bad.mcap");
    let mut passed = Vec::new();
    for &(at, bit) in &flips {
        let mut b = buf.clone();
        b[at] ^= bit;
        std::fs::write(&bad, &b).expect("write");
        let (code, stderr) = check(&bad);
        assert!(!stderr.contains("panicked"), "flip at {at}: {stderr}");
        if code == Some(0) {
            passed.push(at);
        } else {
            assert_eq!(code, Some(2), "flip at {at}: {stderr}");
        }
    }
    eprintln!(
        "{} flips ({} inside {} chunks): {} passed --check",
        flips.len(),
        40,
        chunks.len(),
        passed.len()
    );
    assert!(passed.is_empty(), "flips at {passed:?} passed --check");
}

#[test]
fn a_chunk_flip_is_reported_with_its_offset_and_recover_keeps_the_rest() {
    let dir = tempfile::tempdir().expect("tempdir");
    let good = dir.path().join("good.mcap");
    record(&good, &[]);
    let mut buf = std::fs::read(&good).expect("read");
    let recs = records(&buf);
    let chunks: Vec<_> = recs.iter().filter(|r| r.0 == 0x06).collect();
    let (_, off, len) = *chunks[chunks.len() / 2];
    buf[off + len - 3] ^= 0x04;
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, &buf).expect("write");
    let (code, stderr) = check(&bad);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!("chunk at byte {off}")),
        "offset {off} not named: {stderr}"
    );
    let out = dir.path().join("fixed.mcap");
    let r = benthic()
        .args(["replay", p(&bad), "--recover", p(&out)])
        .output()
        .expect("recover");
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "left out a damaged record: {}: chunk at byte {off}",
            bad.display()
        )),
        "{stderr}"
    );
    let fixed = std::fs::read(&out).expect("recovered file");
    let s = benthic::replay::mcap_log::scan(&fixed, &out).expect("the recovered file verifies");
    let orig =
        benthic::replay::mcap_log::scan(&std::fs::read(&good).expect("read"), &good).expect("scan");
    assert!(
        s.messages.len() < orig.messages.len() && s.messages.len() > orig.messages.len() * 9 / 10,
        "{} of {} messages kept",
        s.messages.len(),
        orig.messages.len()
    );
    // Again onto the same output: refused without --force, the first result untouched.
    let again = benthic()
        .args(["replay", p(&bad), "--recover", p(&out)])
        .output()
        .expect("recover");
    assert_eq!(again.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&again.stderr)
            .contains("already exists (use --force to replace it)")
    );
    assert_eq!(std::fs::read(&out).ok(), Some(fixed.clone()));
    let forced = benthic()
        .args(["replay", p(&bad), "--recover", p(&out), "--force"])
        .output()
        .expect("recover");
    assert!(forced.status.success());
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .expect("list")
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(names.is_empty(), "temporary files left: {names:?}");
}

#[test]
fn stale_parts_of_an_older_run_are_not_read_as_part_of_a_new_one() {
    let dir = tempfile::tempdir().expect("tempdir");
    let r = dir.path().join("r.mcap");
    record(&r, &["--rotate-s", "30"]);
    assert!(
        dir.path().join("r-0001.mcap").exists(),
        "the first run rotated"
    );
    let (code, stderr) = check(&r);
    assert_eq!(code, Some(0), "{stderr}");
    // A new run under the same name is refused (the file and its stale parts exist)...
    let again = benthic()
        .args([
            "sim",
            "--record",
            p(&r),
            "--scenario",
            "case1",
            "--seed",
            "3",
        ])
        .output()
        .expect("sim");
    assert_eq!(again.status.code(), Some(2));
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(
        err.contains("r-0001.mcap already exists (a part of an older recording"),
        "{err}"
    );
    // ... unless forced, in one part: r-0001.mcap… are stale.
    record(&r, &["--scenario", "case1", "--seed", "3", "--force"]);
    let (code, stderr) = check(&r);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(
        stderr.contains("r-0001.mcap is not part 1 of this run"),
        "{stderr}"
    );
    // Named explicitly, parts of two runs are an error, not one log.
    let out = benthic()
        .args([
            "replay",
            p(&r),
            p(&dir.path().join("r-0001.mcap")),
            "--check",
        ])
        .output()
        .expect("replay");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not part 1 of the run in"));
}

#[test]
fn outputs_are_not_replaced_without_force_and_a_planted_symlink_is_not_followed() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let victim = dir.path().join("victim.txt");
    std::fs::write(&victim, "precious").expect("write");
    let out = dir.path().join("cal.toml");
    std::os::unix::fs::symlink(&victim, &out).expect("symlink");
    let log = data.join("chassis-small.csv");
    let cal = |extra: &[&str]| {
        benthic()
            .args(["calibrate", p(&log), "--out", p(&out)])
            .args(extra)
            .output()
            .expect("calibrate")
    };
    let first = cal(&[]);
    assert_eq!(first.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&first.stderr).contains("already exists"));
    let forced = cal(&["--force"]);
    assert!(
        forced.status.success(),
        "{}",
        String::from_utf8_lossy(&forced.stderr)
    );
    assert_eq!(
        std::fs::read_to_string(&victim).ok().as_deref(),
        Some("precious")
    );
    assert!(
        std::fs::read_to_string(&out).is_ok_and(|t| t.contains("[left]") || t.contains("left"))
    );
    // sim --out: a second run into the same directory is refused as a whole.
    let sim_out = dir.path().join("sim");
    let sim = |extra: &[&str]| {
        benthic()
            .args([
                "sim",
                "--controller",
                "mpc",
                "--correction-only",
                "--out",
                p(&sim_out),
            ])
            .args(extra)
            .output()
            .expect("sim")
    };
    assert!(sim(&[]).status.success());
    let before = std::fs::read(sim_out.join("summary.json")).expect("summary");
    let again = sim(&["--seed", "4"]);
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("already exists (use --force"));
    assert_eq!(
        std::fs::read(sim_out.join("summary.json")).ok(),
        Some(before.clone())
    );
    assert!(sim(&["--seed", "4", "--force"]).status.success());
    assert_ne!(
        std::fs::read(sim_out.join("summary.json")).ok(),
        Some(before)
    );
}

/// A write that fails midway (the file-size limit, RLIMIT_FSIZE, stands in for a full disk:
/// past it writes fail with EFBIG, SIGXFSZ ignored) leaves every output either as it was or
/// complete, and no temporary file behind.
#[test]
fn a_write_that_fails_midway_leaves_old_or_complete_outputs_and_no_temporary_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (old_copy, new, reference) = (
        dir.path().join("old-copy"),
        dir.path().join("new"),
        dir.path().join("reference"),
    );
    let sim = |out: &Path, seed: &str| {
        benthic()
            .args([
                "sim",
                "--controller",
                "mpc",
                "--correction-only",
                "--seed",
                seed,
            ])
            .arg("--out")
            .arg(out)
            .output()
            .expect("sim")
    };
    assert!(sim(&new, "1").status.success());
    assert!(sim(&reference, "2").status.success());
    std::fs::create_dir(&old_copy).expect("dir");
    for e in std::fs::read_dir(&new).expect("list") {
        let e = e.expect("entry");
        std::fs::copy(e.path(), old_copy.join(e.file_name())).expect("copy");
    }
    let limited = std::process::Command::new("sh")
        .arg("-c")
        .arg(
            "trap '' XFSZ; ulimit -f 8; exec \"$0\" sim --controller mpc --correction-only --seed 2 --out \"$1\" --force",
        )
        .arg(env!("CARGO_BIN_EXE_benthic"))
        .arg(&new)
        .output()
        .expect("sh");
    let err = String::from_utf8_lossy(&limited.stderr);
    assert_eq!(limited.status.code(), Some(2), "{err}");
    assert!(err.contains("cannot write"), "{err}");
    let mut kept = 0;
    for e in std::fs::read_dir(&new).expect("list") {
        let e = e.expect("entry");
        let name = e.file_name().to_string_lossy().into_owned();
        assert!(!name.starts_with('.'), "temporary file left: {name}");
        let now = std::fs::read(e.path()).expect("read");
        let before = std::fs::read(old_copy.join(&name)).ok();
        let complete = std::fs::read(reference.join(&name)).expect("reference");
        if now != complete {
            kept += 1;
            assert_eq!(
                Some(&now),
                before.as_ref(),
                "{name} is neither the old nor the new file"
            );
        }
    }
    assert!(
        kept > 0,
        "the limit stopped no write: raise the test's file sizes"
    );
}
