//! Where log lines go: the systemd journal (structured fields, via `tracing-journald`) when the
//! process runs under systemd with its stderr connected to the journal, the human format on
//! stderr otherwise. The level filter is `RUST_LOG` (`tracing-subscriber`'s EnvFilter syntax,
//! e.g. `benthic=debug,warn`), with a per-command default.

use tracing_subscriber::EnvFilter;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

/// Which sink [`init`] chose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sink {
    Journald,
    Stderr,
}

/// The sink for an environment: systemd sets `JOURNAL_STREAM` (`DEVICE:INODE` of the journal
/// stream) on a service whose stdout/stderr go to the journal; as systemd.exec(5) advises, it
/// counts only if stderr is still that stream (`stderr`: its device and inode, `None` if
/// unknown), since a child started from the service inherits the variable but maybe not the
/// stream. `BENTHIC_LOG=stderr|journald` forces one.
pub fn choose(
    journal_stream: Option<&str>,
    stderr: Option<(u64, u64)>,
    forced: Option<&str>,
) -> Sink {
    match (forced, journal_stream) {
        (Some("stderr"), _) => Sink::Stderr,
        (Some("journald"), _) => Sink::Journald,
        (_, Some(s)) => {
            let parsed = s
                .split_once(':')
                .and_then(|(d, i)| Some((d.parse::<u64>().ok()?, i.parse::<u64>().ok()?)));
            match (parsed, stderr) {
                (Some(js), Some(fd)) if js == fd => Sink::Journald,
                // Cannot tell what stderr is: trust the variable.
                (Some(_), None) => Sink::Journald,
                _ => Sink::Stderr,
            }
        }
        _ => Sink::Stderr,
    }
}

/// Device and inode of our stderr.
fn stderr_id() -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    let m = std::fs::metadata("/proc/self/fd/2").ok()?;
    Some((m.dev(), m.ino()))
}

/// Installs the global subscriber. `default_filter` applies when `RUST_LOG` is unset or invalid.
/// Falls back to stderr when the journal socket cannot be opened.
pub fn init(default_filter: &str) -> Sink {
    let filter =
        || EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default_filter));
    let js = std::env::var("JOURNAL_STREAM").ok();
    let forced = std::env::var("BENTHIC_LOG").ok();
    if choose(js.as_deref(), stderr_id(), forced.as_deref()) == Sink::Journald {
        match tracing_journald::layer() {
            Ok(layer) => {
                let layer = layer.with_syslog_identifier("benthic".into());
                if tracing_subscriber::registry()
                    .with(filter())
                    .with(layer)
                    .try_init()
                    .is_ok()
                {
                    return Sink::Journald;
                }
            }
            Err(e) => eprintln!("benthic: journald unavailable ({e}); logging to stderr"),
        }
    }
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter())
        .with_writer(std::io::stderr)
        .try_init();
    Sink::Stderr
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn journald_under_systemd_stderr_on_a_terminal() {
        assert_eq!(
            choose(Some("8:12345"), Some((8, 12345)), None),
            Sink::Journald
        );
        assert_eq!(
            choose(Some("8:12345"), Some((8, 999)), None),
            Sink::Stderr,
            "stderr is no longer the journal"
        );
        assert_eq!(choose(Some("8:12345"), None, None), Sink::Journald);
        assert_eq!(choose(None, Some((8, 12345)), None), Sink::Stderr);
        assert_eq!(choose(Some(""), None, None), Sink::Stderr);
        assert_eq!(choose(Some("garbage"), None, None), Sink::Stderr);
        assert_eq!(
            choose(Some("8:12345"), Some((8, 12345)), Some("stderr")),
            Sink::Stderr
        );
        assert_eq!(choose(None, None, Some("journald")), Sink::Journald);
    }
}
