//! Named scenarios: sets of stick-slip friction and stimulus-surface values
//! (`configs/scenarios.toml`, embedded), laid under a config's own `[sensor]` keys.
//!
//! `ideal` is the bench before these models (the library's [`crate::SensorConfig`]
//! defaults: one μ, a flat and level object); `lab` is the lab's printed object under the
//! arm, calibrated against the paper's disk lap as closely as its physical ranges allow (see
//! `docs/scenarios.md`), and the scenario of a config that names none
//! ([`Scenario::DEFAULT`]). A scenario sets base values only: a key the config sets itself
//! under `[sensor.friction]` or `[sensor.surface]` wins.

use crate::error::SimError;
use serde::{Deserialize, Serialize};

/// The embedded scenario file.
pub const SCENARIOS_TOML: &str = include_str!("../../configs/scenarios.toml");

/// A named scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scenario {
    /// The bench before stick-slip and the surface: μ_s = μ_k, a flat and level object
    /// (the library's `SensorConfig::default()`).
    Ideal,
    /// The lab: stick-slip and a tilted, uneven printed object (docs/scenarios.md). The
    /// scenario of a config or command that names none.
    #[default]
    Lab,
}

impl Scenario {
    /// The scenario of a config that names none, and of a command without `--scenario`.
    pub const DEFAULT: Scenario = Scenario::Lab;

    /// Every scenario, in the order of the file.
    pub const ALL: [Scenario; 2] = [Scenario::Ideal, Scenario::Lab];

    /// The name in configs and on the command line.
    pub fn as_str(&self) -> &'static str {
        match self {
            Scenario::Ideal => "ideal",
            Scenario::Lab => "lab",
        }
    }

    /// The scenario's `[sensor]` keys (`friction`, `surface` tables) from the embedded file.
    pub fn sensor_table(&self) -> Result<toml::Table, SimError> {
        let all: toml::Table =
            toml::from_str(SCENARIOS_TOML).map_err(|e| SimError::ConfigParse {
                path: "configs/scenarios.toml (embedded)".into(),
                line: None,
                message: e.message().trim().replace('\n', " "),
            })?;
        match all.get(self.as_str()) {
            Some(toml::Value::Table(t)) => Ok(t.clone()),
            None => Ok(toml::Table::new()),
            Some(other) => Err(SimError::invalid(
                self.as_str(),
                format!(
                    "configs/scenarios.toml: `{}` must be a table, got {}",
                    self.as_str(),
                    other.type_str()
                ),
            )),
        }
    }

    /// Lay this scenario's keys under the `sensor` table of `config` (a job's or a
    /// simulator config's top level): keys `config` sets itself are kept.
    pub fn lay_under(&self, config: &mut toml::Table) -> Result<(), SimError> {
        let base = self.sensor_table()?;
        let sensor = config
            .entry("sensor")
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        match sensor {
            toml::Value::Table(t) => {
                merge_under(t, &base);
                Ok(())
            }
            other => Err(SimError::invalid(
                "sensor",
                format!("must be a table, got {}", other.type_str()),
            )),
        }
    }
}

impl std::fmt::Display for Scenario {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Scenario {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        Scenario::ALL
            .into_iter()
            .find(|c| c.as_str() == s)
            .ok_or_else(|| {
                SimError::invalid(
                    "scenario",
                    format!("unknown scenario `{s}`; known: ideal, lab"),
                )
            })
    }
}

/// Insert every key of `base` that `target` lacks, recursing into tables both have.
pub fn merge_under(target: &mut toml::Table, base: &toml::Table) {
    for (k, v) in base {
        match (target.get_mut(k), v) {
            (None, _) => {
                target.insert(k.clone(), v.clone());
            }
            (Some(toml::Value::Table(t)), toml::Value::Table(b)) => merge_under(t, b),
            _ => {}
        }
    }
}

/// The scenario a config table names in its top-level `scenario` key, laid under its
/// `sensor` table. A missing key is [`Scenario::DEFAULT`], written into the table so that
/// the resolved config records it.
pub fn resolve_in(config: &mut toml::Table) -> Result<Scenario, SimError> {
    let v = config
        .entry("scenario")
        .or_insert_with(|| toml::Value::String(Scenario::DEFAULT.as_str().into()));
    let name = v.as_str().ok_or_else(|| {
        SimError::invalid(
            "scenario",
            format!("must be a string (ideal, lab), got {}", v.type_str()),
        )
    })?;
    let scenario: Scenario = name.parse()?;
    scenario.lay_under(config)?;
    Ok(scenario)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SensorConfig;

    fn sensor_of(mut t: toml::Table) -> SensorConfig {
        resolve_in(&mut t).expect("known scenario");
        t.remove("scenario");
        let s = t.remove("sensor").expect("a sensor table");
        s.try_into().expect("a valid sensor table")
    }

    #[test]
    fn ideal_is_the_library_default_and_lab_is_inside_its_ranges_and_the_default_scenario() {
        let mut t = toml::Table::new();
        t.insert("scenario".into(), "ideal".into());
        assert_eq!(sensor_of(t), SensorConfig::default());
        let mut t = toml::Table::new();
        t.insert("scenario".into(), "lab".into());
        let lab = sensor_of(t);
        lab.validate().expect("lab validates");
        assert!(lab.friction.has_stick_slip());
        let ratio = lab.friction.mu_static() / lab.friction.mu;
        assert!((1.1..=2.0).contains(&ratio), "{ratio}");
        assert!((0.3..=0.8).contains(&lab.friction.mu));
        assert!((0.0..=2.0).contains(&lab.surface.tilt_deg));
        assert!((0.1..=0.3).contains(&lab.surface.ridge_spacing_mm));
        assert!((0.0..=0.05).contains(&lab.surface.ridge_amplitude_mm));
        assert!((0.0..=0.3).contains(&lab.surface.waviness_amplitude_mm));
        assert!((20.0..=80.0).contains(&lab.surface.waviness_wavelength_mm));
        assert!((0.05..=2.0).contains(&lab.friction.tangential_stiffness_n_per_mm));
        assert!((1.5..=3.0).contains(&lab.contact.depth_mm));
        assert!(!lab.surface.is_flat());
        // A table that names no scenario gets the default one, recorded in the table.
        assert_eq!(Scenario::DEFAULT, Scenario::Lab);
        let mut t = toml::Table::new();
        assert_eq!(resolve_in(&mut t).unwrap(), Scenario::Lab);
        assert_eq!(t.get("scenario").and_then(|v| v.as_str()), Some("lab"));
        assert_eq!(sensor_of(toml::Table::new()), lab);
    }

    #[test]
    fn a_config_key_overrides_the_scenario_and_unknown_names_are_named() {
        let mut t: toml::Table =
            toml::from_str("scenario = \"lab\"\n[sensor.friction]\nmu_static = 0.6\n").unwrap();
        let s = sensor_of(std::mem::take(&mut t));
        assert_eq!(s.friction.mu_static, Some(0.6));
        let mut lab = toml::Table::new();
        lab.insert("scenario".into(), "lab".into());
        let lab = sensor_of(lab);
        assert_ne!(lab.friction.mu_static, Some(0.6));
        assert_eq!(s.surface, lab.surface);
        let e = "moon".parse::<Scenario>().unwrap_err().to_string();
        assert!(e.contains("moon") && e.contains("ideal, lab"), "{e}");
    }
}
