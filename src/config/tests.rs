//! Parsing and validation of benthic.toml, on in-memory files.
use super::*;
use std::collections::BTreeMap;

/// Files by path, for configs that refer to calibration, scenario and DBC files.
#[derive(Default)]
pub(crate) struct MapFiles(pub BTreeMap<PathBuf, String>);

impl FileSource for MapFiles {
    fn exists(&self, path: &Path) -> bool {
        self.0.contains_key(path)
    }

    fn read(&self, path: &Path, what: &'static str) -> Result<String, String> {
        self.0.get(path).cloned().ok_or_else(|| {
            format!(
                "cannot read {what} {}: No such file or directory (os error 2)",
                path.display()
            )
        })
    }
}

fn parse(text: &str) -> Result<DeployConfig, ConfigError> {
    DeployConfig::from_toml_str(
        text,
        "etc/benthic.toml",
        Path::new("/etc/benthic"),
        &MapFiles::default(),
        &Overrides::default(),
    )
}

fn issues(text: &str) -> Vec<Issue> {
    match parse(text) {
        Err(ConfigError::Invalid { issues, .. }) => issues,
        other => panic!("expected issues, got {other:?}"),
    }
}

#[test]
fn an_empty_file_is_the_vehicle_defaults() {
    let c = parse("").expect("defaults");
    assert_eq!(c.can.iface, "can0");
    assert_eq!(
        c.controller.kind,
        crate::supervisor::ControllerChoice::MpcKf
    );
    assert_eq!(c.safety, SafetyConfig::default());
    assert_eq!(c.mission.scenario.name, "case1");
    assert_eq!(
        c.calibration_source,
        crate::node::spec::Source::Builtin("paper-2024".into())
    );
    assert!(!c.recording.enabled);
}

#[test]
fn sections_lay_over_the_scenario_key_by_key() {
    let c = parse(
        "[mission]\nscenario = \"case1\"\nperiod_ms = 100\n\
         [controller]\nkind = \"mpc-akf\"\n[controller.mpc]\nnp = 30\nnc = 15\nq = [20.0, 20.0, 5.0]\n\
         [estimator]\nposition_var_m2_per_s = 0.01\n\
         [safety]\nlink_timeout_s = 60.0\n[can]\niface = \"vcan3\"\n",
    )
    .expect("valid");
    let s = &c.mission.scenario;
    assert_eq!(s.period, Duration::from_millis(100));
    assert_eq!((s.mpc.np, s.mpc.nc), (30, 15));
    assert_eq!(s.mpc.q, [20.0, 20.0, 5.0]);
    assert_eq!(
        s.mpc.r,
        MpcConfig::default().r,
        "untouched keys keep the scenario's value"
    );
    assert_eq!(s.estimator.position_var_m2_per_s, 0.01);
    assert_eq!(c.safety.link_timeout_s, 60.0);
    assert_eq!(c.can.iface, "vcan3");
}

#[test]
fn every_problem_is_reported_with_field_and_range() {
    let found = issues(
        "bogus = 1\n\
         [safety]\nencoder_timeout_s = 50.0\nins_timeout_s = \"fast\"\n\
         [controller]\nkind = \"pid\"\n[controller.mpc]\nq = [1.0, -1.0, 1.0]\n\
         [can]\niface = \"a b\"\n[recording]\ndir = \"relative\"\nrotate_size_mb = 0\n",
    );
    let fields: Vec<&str> = found.iter().map(|i| i.field.as_str()).collect();
    for want in [
        "bogus",
        "safety.encoder_timeout_s",
        "safety.ins_timeout_s",
        "controller.kind",
        "controller.mpc.q",
        "can.iface",
        "recording.dir",
        "recording.rotate_size_mb",
    ] {
        assert!(fields.contains(&want), "{want} missing from {found:#?}");
    }
    let text = ConfigError::Invalid {
        origin: "etc/benthic.toml".into(),
        issues: found,
    }
    .to_string();
    assert!(text.contains("etc/benthic.toml: safety.encoder_timeout_s: safety.encoder_timeout_s = 50 is out of range; allowed 0.01..=10 s"), "{text}");
    assert!(text.contains("etc/benthic.toml: recording.rotate_size_mb: rotate_size_mb = 0 is out of range; allowed 1..=65536 MB"), "{text}");
}

#[test]
fn referenced_files_resolve_against_the_config_directory() {
    let mut files = MapFiles::default();
    files.0.insert(
        PathBuf::from("/etc/benthic/cal.toml"),
        include_str!("../../calibration/paper-2024.toml").to_string(),
    );
    files.0.insert(
        PathBuf::from("/etc/benthic/missions/m.toml"),
        include_str!("../../scenarios/case1.toml").to_string(),
    );
    let c = DeployConfig::from_toml_str(
        "calibration = \"cal.toml\"\n[mission]\nscenario = \"missions/m.toml\"\n",
        "x.toml",
        Path::new("/etc/benthic"),
        &files,
        &Overrides::default(),
    )
    .expect("valid");
    assert!(matches!(
        &c.calibration_source,
        crate::node::spec::Source::Text { origin, .. } if origin == "/etc/benthic/cal.toml"
    ));
    assert_eq!(c.mission.scenario.origin, "/etc/benthic/missions/m.toml");
    let e = DeployConfig::from_toml_str(
        "calibration = \"gone.toml\"\n",
        "x.toml",
        Path::new("/etc/benthic"),
        &files,
        &Overrides::default(),
    )
    .expect_err("missing");
    assert!(
        e.to_string()
            .contains("x.toml: calibration: cannot read calibration file /etc/benthic/gone.toml"),
        "{e}"
    );
}

#[test]
fn a_scenario_names_its_terrain_and_calibration_and_the_recipe_carries_them() {
    let mut files = MapFiles::default();
    let cal = include_str!("../../calibration/paper-2024.toml")
        .replace("name = \"paper-2024\"", "name = \"mission-cal\"");
    files
        .0
        .insert(PathBuf::from("/etc/benthic/missions/cal.toml"), cal.clone());
    files.0.insert(
        PathBuf::from("/etc/benthic/missions/grid.asc"),
        include_str!("../../tests/data/case2-terrain.asc").to_string(),
    );
    files.0.insert(
        PathBuf::from("/etc/benthic/missions/m.toml"),
        format!(
            "calibration = \"cal.toml\"\n{}",
            include_str!("../../scenarios/case2.toml").replace("case2-terrain.asc", "grid.asc")
        ),
    );
    let c = DeployConfig::from_toml_str(
        "[mission]\nscenario = \"missions/m.toml\"\n",
        "x.toml",
        Path::new("/etc/benthic"),
        &files,
        &Overrides::default(),
    )
    .expect("valid");
    assert_eq!(
        c.calibration.name, "mission-cal",
        "the scenario's own calibration"
    );
    assert!(
        !c.mission.scenario.obstacles.is_empty(),
        "the grid beside it"
    );
    // The recipe a recording of this config stores rebuilds the same mission with no files.
    let r = crate::node::recipe::RunRecipe::from_json(&c.recipe(1.0).to_json()).expect("json");
    let s = r.scenario().expect("from the recipe alone");
    assert_eq!(s.obstacles, c.mission.scenario.obstacles);
    assert_eq!(r.calibration().expect("calibration").name, "mission-cal");
    // The config's own calibration wins over the scenario's.
    files.0.insert(
        PathBuf::from("/etc/benthic/cal.toml"),
        include_str!("../../calibration/paper-2024.toml").to_string(),
    );
    let c = DeployConfig::from_toml_str(
        "calibration = \"cal.toml\"\n[mission]\nscenario = \"missions/m.toml\"\n",
        "x.toml",
        Path::new("/etc/benthic"),
        &files,
        &Overrides::default(),
    )
    .expect("valid");
    assert_eq!(c.calibration.name, "paper-2024");
}

#[test]
fn overrides_beat_the_file_and_cross_checks_run_on_the_result() {
    let mut o = Overrides::default();
    o.set("can.iface", "vcan9");
    o.set("safety.start", "auto");
    let c = DeployConfig::from_toml_str(
        "[can]\niface = \"can0\"\n",
        "x",
        Path::new("/"),
        &MapFiles::default(),
        &o,
    )
    .expect("valid");
    assert_eq!(c.can.iface, "vcan9");
    assert_eq!(c.safety.start, crate::safety::StartPolicy::Auto);
    // Commands would expire before their 1 s tick.
    let e = issues("[safety]\ncommand_max_age_s = 0.5\n");
    assert!(
        e[0].message.contains("shorter than the control period"),
        "{e:?}"
    );
    let e = issues("[vehicle]\nmax_speed_mps = 0.5\n");
    assert_eq!(e[0].field, "vehicle.max_speed_mps", "{e:?}");
}

#[test]
fn effective_config_renders_as_toml_and_json() {
    let c = parse("[vehicle]\nname = \"collector-1\"\n").expect("valid");
    let e = effective::Effective::of(&c);
    let t = e.to_toml().expect("toml");
    assert!(t.contains("name = \"collector-1\""), "{t}");
    assert!(t.contains("[controller.mpc]"), "{t}");
    let back: toml::Table = toml::from_str(&t).expect("round trip");
    assert_eq!(back["safety"]["encoder_timeout_s"].as_float(), Some(0.2));
    let j: serde_json::Value = serde_json::from_str(&e.to_json().expect("json")).expect("json");
    assert_eq!(j["can"]["iface"], "can0");
    assert_eq!(j["can"]["contract"], "embedded");
}
