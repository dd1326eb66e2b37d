//! One rule, shared by every test binary, for the checks that run a Python reference reader
//! (python-cantools, the PyPI `mcap` reader): `BENTHIC_PYTHON` names the interpreter, and
//! without it such a check FAILS — unless the skip is asked for by name with
//! `BENTHIC_SKIP_PYTHON=1`, which is printed loudly. A plain `cargo test` on a machine without
//! the venv is therefore red, not silently green; `scripts/test-all.sh` makes the venv.

/// The variable that names the interpreter.
pub const PYTHON_VAR: &str = "BENTHIC_PYTHON";
/// The variable that skips the Python checks on purpose (value `1`).
pub const SKIP_VAR: &str = "BENTHIC_SKIP_PYTHON";

/// The decision, from the two variables' values: `Ok(Some(python))` to run, `Ok(None)` to
/// skip (asked for), `Err(why)` to fail.
pub fn decide(python: Option<&str>, skip: Option<&str>) -> Result<Option<String>, String> {
    match (python, skip) {
        (Some(p), _) if !p.is_empty() => Ok(Some(p.to_string())),
        (_, Some("1")) => Ok(None),
        _ => Err(format!(
            "{PYTHON_VAR} is unset: this check needs a python with cantools and mcap:\n  \
             python3 -m venv target/py-tools && target/py-tools/bin/pip install \
             cantools==45.1.0 mcap==1.6.0\n  \
             export {PYTHON_VAR}=$PWD/target/py-tools/bin/python\n\
             (scripts/test-all.sh does this; set {SKIP_VAR}=1 to skip the Python checks on \
             purpose)"
        )),
    }
}

/// The interpreter for the check `what`, `None` when skipping was asked for; panics otherwise.
pub fn python(what: &str) -> Option<String> {
    let var = |k: &str| std::env::var(k).ok();
    match decide(var(PYTHON_VAR).as_deref(), var(SKIP_VAR).as_deref()) {
        Ok(Some(p)) => Some(p),
        Ok(None) => {
            // Straight to the stderr fd: the test harness captures `eprintln!` of a passing
            // test, and a skip must show in every run's output.
            use std::io::Write;
            let _ = writeln!(
                std::io::stderr(),
                "\n*** {what} SKIPPED on purpose ({SKIP_VAR}=1): the Python reference check \
                 did NOT run ***\n"
            );
            None
        }
        Err(why) => panic!("{what}: {why}"),
    }
}

#[cfg(test)]
mod tests {
    use super::decide;

    #[test]
    fn python_checks_fail_unless_skipped_by_name() {
        assert_eq!(
            decide(Some("/venv/python"), None),
            Ok(Some("/venv/python".into()))
        );
        // A named interpreter wins over the skip: the check runs.
        assert_eq!(
            decide(Some("/venv/python"), Some("1")),
            Ok(Some("/venv/python".into()))
        );
        assert_eq!(decide(None, Some("1")), Ok(None));
        assert_eq!(decide(Some(""), Some("1")), Ok(None));
        for skip in [None, Some("0"), Some(""), Some("yes")] {
            assert!(decide(None, skip).is_err(), "{skip:?}");
            assert!(decide(Some(""), skip).is_err(), "{skip:?}");
        }
    }
}
