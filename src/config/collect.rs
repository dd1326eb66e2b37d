//! Finding EVERY problem in a config section, not just the first, while reusing the modules'
//! own validated types (whose `validate()` stops at the first bad field).
//!
//! A section is laid over a base value (the defaults, or the mission scenario's values) key by
//! key. First each key alone is deserialised over the base: that catches unknown keys and wrong
//! types per key. Then the remaining keys together are validated; the field a validation error
//! names is traced back to its key, that key is set aside (the base value takes its place) and
//! validation runs again, until it passes. Each pass reports one issue, so a section with n bad
//! keys reports n issues.

use serde::Serialize;
use serde::de::DeserializeOwned;

/// One problem: the config path of the field (`safety.encoder_timeout_s`, `controller.mpc.q`)
/// and what is wrong with it (value and allowed range, from the module's own error).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Issue {
    pub field: String,
    pub message: String,
}

/// Issues of one file, in the order found.
#[derive(Debug, Default)]
pub struct Issues(pub Vec<Issue>);

impl Issues {
    pub fn push(&mut self, field: impl Into<String>, message: impl std::fmt::Display) {
        self.0.push(Issue {
            field: field.into(),
            message: message.to_string(),
        });
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// Recursively lays `over` onto `base` (tables merge, anything else replaces).
pub fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

/// The top-level key a validation error's field refers to: `mpc.q[0]` → `q`,
/// `estimator.heading.gate_nis` → `heading`, `encoder_timeout_s` → itself. `prefix` is the
/// module's own prefix (`mpc.`, `safety.`), stripped when present.
pub fn key_of_field(field: &str, prefix: &str) -> String {
    let f = field.strip_prefix(prefix).unwrap_or(field);
    f.split(['.', '[']).next().unwrap_or(f).to_string()
}

/// How a section's validation error is read: its message and the field it names.
pub struct Validator<'a, T, E> {
    pub validate: &'a dyn Fn(&T) -> Result<(), E>,
    /// The key (top-level in the section) an error refers to, if it names one.
    pub key_of: &'a dyn Fn(&E) -> Option<String>,
}

fn deserialize<T: DeserializeOwned>(t: &toml::Table) -> Result<T, String> {
    T::deserialize(toml::Value::Table(t.clone())).map_err(|e| {
        // toml's value deserialiser ends its messages with a newline or a span-less note.
        e.to_string().trim().replace('\n', " ")
    })
}

/// Lays the section table `value` (at config path `path`) over `base` and validates the result,
/// pushing every problem into `issues`. Returns the value when the section is clean.
pub fn section<T, E>(
    issues: &mut Issues,
    path: &str,
    base: &T,
    value: Option<&toml::Value>,
    v: &Validator<'_, T, E>,
) -> Option<T>
where
    T: DeserializeOwned + Serialize + Clone,
    E: std::fmt::Display,
{
    let base_table = match toml::Table::try_from(base) {
        Ok(t) => t,
        Err(e) => {
            issues.push(path, format!("internal: default not representable: {e}"));
            return None;
        }
    };
    let over = match value {
        None => toml::Table::new(),
        Some(toml::Value::Table(t)) => t.clone(),
        Some(other) => {
            issues.push(
                path,
                format!("expected a table [{path}], found a {}", other.type_str()),
            );
            return None;
        }
    };
    let mut kept = toml::Table::new();
    let mut clean = true;
    for (k, val) in &over {
        let mut one = base_table.clone();
        let mut single = toml::Table::new();
        single.insert(k.clone(), val.clone());
        merge(&mut one, &single);
        match deserialize::<T>(&one) {
            Ok(_) => {
                kept.insert(k.clone(), val.clone());
            }
            Err(e) => {
                clean = false;
                issues.push(format!("{path}.{k}"), e);
            }
        }
    }
    // Each pass drops one key; a section has far fewer keys than this.
    for _ in 0..=over.len() {
        let mut all = base_table.clone();
        merge(&mut all, &kept);
        let t: T = match deserialize(&all) {
            Ok(t) => t,
            Err(e) => {
                issues.push(path, e);
                return None;
            }
        };
        match (v.validate)(&t) {
            Ok(()) => return clean.then_some(t),
            Err(e) => {
                clean = false;
                let key = (v.key_of)(&e);
                let field = match &key {
                    Some(k) if kept.contains_key(k) => format!("{path}.{k}"),
                    _ => path.to_string(),
                };
                issues.push(field, &e);
                match key {
                    Some(k) if kept.remove(&k).is_some() => {}
                    // The error lies in the base values or across keys: nothing left to drop.
                    _ => return None,
                }
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::safety::{SafetyConfig, SafetyError};

    fn safety_validator() -> (
        impl Fn(&SafetyConfig) -> Result<(), SafetyError>,
        impl Fn(&SafetyError) -> Option<String>,
    ) {
        (
            |s: &SafetyConfig| s.validate(),
            |e: &SafetyError| match e {
                SafetyError::OutOfRange { field, .. } => Some(key_of_field(field, "safety.")),
            },
        )
    }

    fn run(text: &str) -> (Option<SafetyConfig>, Vec<Issue>) {
        let v: toml::Value = toml::from_str(text).expect("toml");
        let (val, key) = safety_validator();
        let mut issues = Issues::default();
        let out = section(
            &mut issues,
            "safety",
            &SafetyConfig::default(),
            Some(&v),
            &Validator {
                validate: &val,
                key_of: &key,
            },
        );
        (out, issues.0)
    }

    #[test]
    fn every_bad_key_is_reported_once_with_its_path() {
        let (out, issues) = run("encoder_timeout_s = 99.0\n\
             ins_timeout_s = \"fast\"\n\
             bogus = 1\n\
             dead_reckoning_s = 0.0\n\
             link_timeout_s = 60.0\n");
        assert!(out.is_none());
        let fields: Vec<&str> = issues.iter().map(|i| i.field.as_str()).collect();
        assert_eq!(
            fields,
            vec![
                "safety.bogus",
                "safety.ins_timeout_s",
                "safety.encoder_timeout_s",
                "safety.dead_reckoning_s"
            ],
            "{issues:#?}"
        );
        assert!(
            issues[0].message.contains("unknown field `bogus`"),
            "{issues:?}"
        );
        assert!(issues[1].message.contains("invalid type"), "{issues:?}");
        assert!(issues[2].message.contains("99") && issues[2].message.contains("0.01..=10 s"));
        assert!(issues[3].message.contains("0.1..=3600 s"));
    }

    #[test]
    fn a_clean_section_is_laid_over_the_base() {
        let (out, issues) = run("link_timeout_s = 60.0\n");
        assert!(issues.is_empty(), "{issues:?}");
        let s = out.expect("clean");
        assert_eq!(s.link_timeout_s, 60.0);
        assert_eq!(
            s.encoder_timeout_s,
            SafetyConfig::default().encoder_timeout_s
        );
    }

    #[test]
    fn nested_tables_merge_and_fields_map_to_keys() {
        let mut a: toml::Table = toml::from_str("[x]\na = 1\nb = 2\n").expect("toml");
        let b: toml::Table = toml::from_str("[x]\nb = 3\n").expect("toml");
        merge(&mut a, &b);
        assert_eq!(a["x"]["a"].as_integer(), Some(1));
        assert_eq!(a["x"]["b"].as_integer(), Some(3));
        assert_eq!(key_of_field("mpc.q[0]", "mpc."), "q");
        assert_eq!(key_of_field("heading.gate_nis", "estimator."), "heading");
        assert_eq!(key_of_field("history_s", "estimator."), "history_s");
    }
}
