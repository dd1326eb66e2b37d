//! Shell of `benthic calibrate`: reads and hashes the logs, runs the pure pipeline, writes the calibration and the plot atomically, and returns what to print.
//!
//! Nothing is written unless the whole calibration succeeded and its TOML loads back; each file
//! is written to a temporary file in the target directory and renamed over the target, so a
//! reader never sees half a calibration.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use super::csv_log::InputKind;
use super::{
    CalibrateConfig, CalibrateError, LogText, OutputMeta, calibrate, plot, report, to_calibration,
};
use crate::correction::{Calibration, SourceLog};
use crate::fsio::{self, Replace};

/// Everything the `calibrate` subcommand was told.
#[derive(Debug, Clone, PartialEq)]
pub struct CliOptions {
    pub logs: Vec<PathBuf>,
    pub kind: InputKind,
    pub config: CalibrateConfig,
    /// Calibration TOML to write.
    pub out: Option<PathBuf>,
    /// SVG figure to write.
    pub plot: Option<PathBuf>,
    pub json: bool,
    /// Calibration name; default: the stem of `out`, else "chassis-test".
    pub name: Option<String>,
    /// `YYYY-MM-DD` (the binary takes it from the system clock).
    pub date: String,
    /// e.g. "benthic 0.1.0".
    pub tool_version: String,
    /// Replace an existing `out` / `plot` (otherwise refused).
    pub force: bool,
}

/// What the run produced.
#[derive(Debug, Clone, PartialEq)]
pub struct CliOutput {
    /// The report (text or JSON) for standard output.
    pub stdout: String,
    pub calibration: Calibration,
    /// Files written, in order.
    pub written: Vec<PathBuf>,
}

/// Lowercase hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    let mut s = String::with_capacity(64);
    for b in digest {
        s.push_str(&format!("{b:02x}"));
    }
    s
}

/// `YYYY-MM-DD` (UTC) of a Unix time, by the days-to-civil algorithm (proleptic Gregorian).
pub fn iso_date_from_unix_s(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02}")
}

/// Writes one output of the run (fsio::write_atomic; an existing file only with `force`).
fn write_output(path: &Path, bytes: &[u8], force: bool) -> Result<(), CalibrateError> {
    let replace = if force {
        Replace::Allowed
    } else {
        Replace::Never
    };
    Ok(fsio::write_atomic(path, bytes, replace)?)
}

fn header_comment(c: &Calibration, meta: &OutputMeta) -> String {
    let mut s = format!(
        "# Drive-wheel speed correction v_real = f(w) per track (Eq. 22), fitted by `benthic calibrate`\n# ({}, {}) from chassis-test logs:\n",
        meta.tool_version, meta.date
    );
    for l in &meta.source_logs {
        s.push_str(&format!("#   {}  sha256 {}\n", l.file, l.sha256));
    }
    s.push_str(&format!(
        "# Coefficients ascend in powers of the wheel speed in rad/s; range is the calibrated\n# wheel-speed interval (lowest and highest steady point); f is strictly increasing there.\n# Calibration {:?}.\n\n",
        c.name
    ));
    s
}

/// Runs `benthic calibrate` end to end.
pub fn run_cli(opts: &CliOptions) -> Result<CliOutput, CalibrateError> {
    if opts.logs.is_empty() {
        return Err(CalibrateError::NoLogs);
    }
    let mut texts = Vec::with_capacity(opts.logs.len());
    let mut source_logs = Vec::with_capacity(opts.logs.len());
    for path in &opts.logs {
        let shown = path.display().to_string();
        let bytes = fsio::read_bytes(path, "chassis-test log", fsio::limit::LOG_BYTES)?;
        source_logs.push(SourceLog {
            file: path
                .file_name()
                .map_or_else(|| shown.clone(), |n| n.to_string_lossy().into_owned()),
            sha256: sha256_hex(&bytes),
        });
        let text = String::from_utf8(bytes).map_err(|e| CalibrateError::NotUtf8 {
            path: shown.clone(),
            offset: e.utf8_error().valid_up_to(),
        })?;
        texts.push((shown, text));
    }
    let logs: Vec<LogText<'_>> = texts
        .iter()
        .map(|(origin, text)| LogText {
            origin,
            text,
            kind: opts.kind,
        })
        .collect();
    let run = calibrate(&logs, &opts.config)?;
    let name = opts.name.clone().unwrap_or_else(|| {
        opts.out.as_ref().and_then(|p| p.file_stem()).map_or_else(
            || "chassis-test".to_string(),
            |s| s.to_string_lossy().into_owned(),
        )
    });
    let meta = OutputMeta {
        name,
        date: opts.date.clone(),
        tool_version: opts.tool_version.clone(),
        source_logs,
    };
    let calibration = to_calibration(&run, &meta)?;
    let toml = format!(
        "{}{}",
        header_comment(&calibration, &meta),
        calibration.to_toml_string()
    );
    let svg = match &opts.plot {
        Some(p) => Some(
            plot::render_svg(&run).map_err(|message| CalibrateError::Plot {
                path: p.display().to_string(),
                message,
            })?,
        ),
        None => None,
    };
    let mut written = Vec::new();
    if let Some(out) = &opts.out {
        write_output(out, toml.as_bytes(), opts.force)?;
        written.push(out.clone());
    }
    if let (Some(p), Some(svg)) = (&opts.plot, &svg) {
        write_output(p, svg.as_bytes(), opts.force)?;
        written.push(p.clone());
    }
    let stdout = if opts.json {
        let mut v = report::report_json(&run);
        if let Some(o) = v.as_object_mut() {
            let path = |p: &Option<PathBuf>| {
                p.as_ref()
                    .map_or(serde_json::Value::Null, |p| p.display().to_string().into())
            };
            o.insert(
                "calibration_name".to_string(),
                calibration.name.clone().into(),
            );
            o.insert("output".to_string(), path(&opts.out));
            o.insert("plot".to_string(), path(&opts.plot));
        }
        format!("{v}\n")
    } else {
        let mut s = report::report_text(&run);
        for p in &written {
            s.push_str(&format!("wrote {}\n", p.display()));
        }
        if opts.out.is_none() {
            s.push_str("no --out given: calibration not written\n");
        }
        s
    };
    Ok(CliOutput {
        stdout,
        calibration,
        written,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn civil_dates() {
        assert_eq!(iso_date_from_unix_s(0), "1970-01-01");
        // 2000-02-29 (leap day of a century leap year) = day 11016.
        assert_eq!(iso_date_from_unix_s(11_016 * 86_400 + 86_399), "2000-02-29");
        assert_eq!(iso_date_from_unix_s(11_017 * 86_400), "2000-03-01");
        // 2024-07-21, the paper's date: day 19925.
        assert_eq!(iso_date_from_unix_s(19_925 * 86_400), "2024-07-21");
        assert_eq!(iso_date_from_unix_s(1_735_689_599), "2024-12-31");
        assert_eq!(iso_date_from_unix_s(1_735_689_600), "2025-01-01");
    }

    #[test]
    fn sha256_of_known_strings() {
        assert_eq!(
            sha256_hex(b""),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn an_output_is_replaced_only_with_force_and_no_temp_file_is_left() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("c.toml");
        write_output(&p, b"first", false).expect("first write");
        let e = write_output(&p, b"second", false)
            .err()
            .map(|e| e.to_string());
        assert_eq!(
            e,
            Some(format!(
                "{} already exists (use --force to replace it)",
                p.display()
            ))
        );
        write_output(&p, b"second", true).expect("forced write");
        assert_eq!(std::fs::read_to_string(&p).unwrap_or_default(), "second");
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .map(|rd| {
                rd.filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        assert_eq!(names, vec!["c.toml".to_string()]);
        // A missing directory is created; a file in the way is an error naming the target.
        assert!(write_output(&dir.path().join("new/dir/c.toml"), b"x", false).is_ok());
        let bad = dir.path().join("c.toml/d.toml");
        let msg = write_output(&bad, b"x", false).err().map(|e| e.to_string());
        assert!(
            msg.as_ref().is_some_and(|m| m.contains("c.toml/d.toml")),
            "{msg:?}"
        );
    }
}
