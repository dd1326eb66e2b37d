//! The diff/apply decision of a reload.
use super::*;
use crate::config::tests::MapFiles;
use std::path::Path;

fn cfg(text: &str) -> DeployConfig {
    DeployConfig::from_toml_str(
        text,
        "x.toml",
        Path::new("/"),
        &MapFiles::default(),
        &Overrides::default(),
    )
    .expect("valid")
}

#[test]
fn only_tunables_changed_is_applied_with_the_new_values() {
    let old = cfg("[controller.mpc]\nq = [10.0, 10.0, 5.0]\n[safety]\nencoder_timeout_s = 0.2\n");
    let new = cfg(
        "[controller.mpc]\nq = [20.0, 20.0, 5.0]\n[safety]\nencoder_timeout_s = 0.5\n[estimator]\nposition_var_m2_per_s = 0.01\n",
    );
    match plan(&old, &new) {
        ReloadPlan::Apply { changes, tunables } => {
            let fields: Vec<&str> = changes.iter().map(|c| c.field.as_str()).collect();
            assert_eq!(
                fields,
                vec![
                    "controller.mpc.q",
                    "estimator.position_var_m2_per_s",
                    "safety.encoder_timeout_s"
                ]
            );
            assert_eq!(tunables.mpc.q, [20.0, 20.0, 5.0]);
            assert_eq!(tunables.safety.encoder_timeout_s, 0.5);
            assert_eq!(tunables.estimator.position_var_m2_per_s, 0.01);
            assert!(
                describe(&changes).contains("controller.mpc.q: [10.0,10.0,5.0] -> [20.0,20.0,5.0]"),
                "{}",
                describe(&changes)
            );
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn structural_changes_refuse_the_whole_reload() {
    let old = cfg("");
    for (text, field) in [
        (
            "[controller.mpc]\nnp = 12\nq = [20.0, 20.0, 5.0]\n",
            "controller.mpc.np",
        ),
        ("[can]\niface = \"can1\"\n", "can.iface"),
        ("[controller]\nkind = \"mpc-akf\"\n", "controller.kind"),
        ("[mission]\nperiod_ms = 500\n", "mission.period_s"),
        ("[safety]\nstart = \"auto\"\n", "safety.start"),
    ] {
        match plan(&old, &cfg(text)) {
            ReloadPlan::Refused { structural, .. } => {
                assert!(
                    structural.iter().any(|c| c.field == field),
                    "{field}: {structural:?}"
                );
            }
            other => panic!("{text}: {other:?}"),
        }
    }
    assert!(matches!(plan(&old, &cfg("")), ReloadPlan::Unchanged));
    // A refused reload carries the tunable changes it did not apply, for the log.
    match plan(&old, &cfg("[controller.mpc]\nnp = 12\nr = 0.5\n")) {
        ReloadPlan::Refused { tunable, .. } => assert_eq!(tunable[0].field, "controller.mpc.r"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn every_tunable_is_a_leaf_of_the_effective_config() {
    let leaves: Vec<String> = crate::config::effective::Effective::of(&cfg(""))
        .leaves()
        .into_iter()
        .map(|(k, _)| k)
        .collect();
    for t in TUNABLES {
        assert!(
            leaves.iter().any(|l| l == t),
            "{t} is not a key of the effective config"
        );
    }
}

#[test]
fn the_file_reloader_keeps_the_running_config_until_commit() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("benthic.toml");
    std::fs::write(&path, "").expect("write");
    let running = DeployConfig::load(&path, &Overrides::default()).expect("valid");
    let mut r = ConfigReloader::new(path.clone(), Overrides::default(), running);
    std::fs::write(&path, "[safety]\nencoder_timeout_s = 0.4\n").expect("write");
    assert!(matches!(
        r.check(),
        ReloadOutcome::Plan(ReloadPlan::Apply { .. })
    ));
    assert_eq!(r.running().safety.encoder_timeout_s, 0.2);
    r.commit();
    assert_eq!(r.running().safety.encoder_timeout_s, 0.4);
    std::fs::write(&path, "[safety]\nencoder_timeout_s = 40.0\n").expect("write");
    assert!(matches!(r.check(), ReloadOutcome::Invalid(_)));
    r.commit();
    assert_eq!(
        r.running().safety.encoder_timeout_s,
        0.4,
        "nothing pending after an invalid file"
    );
}
