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

/// The sink for an environment: systemd sets `JOURNAL_STREAM` (device:inode of the journal
/// stream) on a service whose stdout/stderr go to the journal. `BENTHIC_LOG=stderr` forces the
/// human format (e.g. `systemd-run --pty`).
pub fn choose(journal_stream: Option<&str>, forced: Option<&str>) -> Sink {
    match (forced, journal_stream) {
        (Some("stderr"), _) => Sink::Stderr,
        (Some("journald"), _) => Sink::Journald,
        (_, Some(s)) if !s.is_empty() => Sink::Journald,
        _ => Sink::Stderr,
    }
}

/// Installs the global subscriber. `default_filter` applies when `RUST_LOG` is unset or invalid.
/// Falls back to stderr when the journal socket cannot be opened.
pub fn init(default_filter: &str) -> Sink {
    let filter =
        || EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default_filter));
    let js = std::env::var("JOURNAL_STREAM").ok();
    let forced = std::env::var("BENTHIC_LOG").ok();
    if choose(js.as_deref(), forced.as_deref()) == Sink::Journald {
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
        assert_eq!(choose(Some("8:12345"), None), Sink::Journald);
        assert_eq!(choose(None, None), Sink::Stderr);
        assert_eq!(choose(Some(""), None), Sink::Stderr);
        assert_eq!(choose(Some("8:12345"), Some("stderr")), Sink::Stderr);
        assert_eq!(choose(None, Some("journald")), Sink::Journald);
    }
}
