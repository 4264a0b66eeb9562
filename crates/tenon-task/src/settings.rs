//! A simulated task's settings as one table, for the bindings that build environments from
//! keyword arguments (the Python package's `gymnasium.make("tenon/PegInHole-v0", ...)`).
//!
//! The table's keys are the training configuration's task keys ([`EnvConfig`], for example
//! `start_mode`, `max_steps`, `hole_estimate_error_mm`, `randomization`), plus:
//! - `peg`: the peg and its hole, as a [`PegVariant`] (`{ shape = "rectangular", sides_mm =
//!   [20, 12] }`), or just a shape name (`"round"`, `"rectangular"`) for that shape's default
//!   size;
//! - `sim`: the probe scenario format's `geometry`, `compliance`, `contact`, `grasp`
//!   sections; `sensor`: the F/T sensor model; `camera`: the simulated camera, or `false` for
//!   a cell without one.
//!
//! Tables merge key by key onto the defaults; an unknown key or a bad value is an error naming
//! it, and the environment is built once (both checks of [`PegInHoleEnv::simulated`]) before
//! the settings are handed out.

use crate::cell::{PegVariant, SimCellConfig};
use crate::env::{EnvConfig, PegInHoleEnv};
use crate::error::TaskError;

/// Keys of the table that are not [`EnvConfig`]'s.
const CELL_KEYS: [&str; 4] = ["peg", "sim", "sensor", "camera"];

/// The settings of a simulated task.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskSettings {
    /// The task.
    pub env: EnvConfig,
    /// The simulated cell.
    pub cell: SimCellConfig,
}

/// Merges the cell section `section` (`sim`, with its `geometry`, `compliance`, `contact` and
/// `grasp` tables; `sensor`; `camera`) of a settings table onto `cell`, key by key: what
/// [`TaskSettings`] and a shift file (`crate::shift`) share. The error names the key.
pub(crate) fn merge_cell_section(
    cell: &mut SimCellConfig,
    section: &str,
    value: &toml::Value,
) -> Result<(), String> {
    let toml::Value::Table(table) = value else {
        return Err(format!("[{section}] must be a table, not {value}"));
    };
    match section {
        "sim" => {
            if let Some((sub, _)) = table.iter().find(|(k, v)| {
                !matches!(k.as_str(), "geometry" | "compliance" | "contact" | "grasp")
                    || !v.is_table()
            }) {
                return Err(format!(
                    "unknown section [sim.{sub}]; sim has geometry, compliance, contact and grasp"
                ));
            }
            cell.sim = tenon_core::overrides::merged_in(&cell.sim, table, "sim")?;
        }
        "sensor" => {
            cell.sensor = tenon_core::overrides::merged_in(&cell.sensor, table, "sensor")?;
        }
        "camera" => {
            let Some(camera) = &cell.camera else {
                return Err("[camera]: this cell has no camera".into());
            };
            cell.camera = Some(tenon_core::overrides::merged_in(camera, table, "camera")?);
        }
        other => return Err(format!("[{other}] is not a section of the cell")),
    }
    Ok(())
}

impl TaskSettings {
    /// The defaults with `table` merged onto them, checked as a whole.
    pub fn from_table(table: &toml::Table) -> Result<Self, TaskError> {
        let bad = |m: String| TaskError::Settings(m);
        let env_keys: toml::Table = table
            .iter()
            .filter(|(k, _)| !CELL_KEYS.contains(&k.as_str()))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        let env: EnvConfig = tenon_core::overrides::merged(&EnvConfig::default(), &env_keys)
            .map_err(|e| {
                bad(format!(
                    "{e} (the task's keys are EnvConfig's, plus {CELL_KEYS:?})"
                ))
            })?;
        let mut cell = SimCellConfig::default();
        for section in ["sim", "sensor", "camera"] {
            match table.get(section) {
                None => {}
                Some(toml::Value::Boolean(false)) if section == "camera" => cell.camera = None,
                Some(value) => merge_cell_section(&mut cell, section, value).map_err(bad)?,
            }
        }
        match table.get("peg") {
            None => {}
            Some(name @ toml::Value::String(_)) => {
                cell.sim.geometry.shape =
                    name.clone().try_into().map_err(|e: toml::de::Error| {
                        bad(format!(
                            "peg {name}: {e}; or give a table such as \
                             {{ shape = \"round\", diameter_mm = 16 }}"
                        ))
                    })?;
            }
            Some(toml::Value::Table(t)) => {
                let peg: PegVariant = toml::Value::Table(t.clone())
                    .try_into()
                    .map_err(|e: toml::de::Error| bad(format!("in peg: {e}")))?;
                peg.validate("peg")
                    .map_err(|e| TaskError::because("settings", e))?;
                peg.apply(&mut cell.sim.geometry, env.randomization.peg_clearance_mm);
            }
            Some(other) => {
                return Err(bad(format!("`peg` must be a name or a table, not {other}")));
            }
        }
        PegInHoleEnv::simulated(env.clone(), &cell, 0)?;
        Ok(Self { env, cell })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tenon_core::geometry::ShapeKind;

    fn settings(text: &str) -> Result<TaskSettings, TaskError> {
        TaskSettings::from_table(
            &toml::from_str(text).map_err(|e| TaskError::Settings(format!("{e}")))?,
        )
    }

    #[test]
    fn an_empty_table_is_the_defaults() {
        let s = settings("").unwrap();
        assert_eq!(s.env, EnvConfig::default());
        assert_eq!(s.cell, SimCellConfig::default());
    }

    #[test]
    fn task_and_cell_keys_land_where_they_belong() {
        let s = settings(
            "start_mode = \"random\"\nmax_steps = 300\npeg = { shape = \"rectangular\", sides_mm = [16, 10] }\n\
             [randomization]\ngrasp_offset_mm = 0.2\n[sim.contact]\nfriction = 0.4\n[camera]\nnoise = 0.01\n",
        )
        .unwrap();
        assert_eq!(s.env.start_mode, crate::env::StartMode::Random);
        assert_eq!(s.env.max_steps, 300);
        assert_eq!(s.env.randomization.grasp_offset_mm, 0.2);
        assert_eq!(s.cell.sim.contact.friction, 0.4);
        assert_eq!(s.cell.sim.geometry.shape, ShapeKind::Rectangular);
        assert_eq!(s.cell.sim.geometry.peg_half_size_mm, [8.0, 5.0]);
        assert_eq!(s.cell.camera.as_ref().map(|c| c.noise), Some(0.01));
        let blind = settings("camera = false\npeg = \"rectangular\"\n").unwrap();
        assert!(blind.cell.camera.is_none());
        assert_eq!(blind.cell.sim.geometry.shape, ShapeKind::Rectangular);
    }

    #[test]
    fn bad_settings_are_refused_with_what_is_wrong() {
        for (text, needle) in [
            ("max_stepz = 3\n", "max_stepz"),
            ("max_steps = -3\n", "max_steps"),
            ("start_mode = \"sideways\"\n", "sideways"),
            ("peg = \"hexagonal\"\n", "hexagonal"),
            (
                "peg = { shape = \"round\", diameter_mm = -4 }\n",
                "peg.diameter_mm = -4 is outside [2, 100] mm",
            ),
            (
                "peg = { shape = \"round\", diameter_mm = 0.001 }\n",
                "peg.diameter_mm = 0.001 is outside [2, 100] mm",
            ),
            (
                "peg = { shape = \"rectangular\", sides_mm = [20, 1e9] }\n",
                "peg.sides_mm[1] = 1e9 is outside [2, 100] mm",
            ),
            (
                "aasm_angles_deg = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, \
                 12.0, 13.0, 14.0, 15.0, 16.0]\n",
                "len(env.aasm_angles_deg) = 17 is outside [0, 16] entries",
            ),
            ("peg = { shape = \"round\", radius_mm = 4 }\n", "radius_mm"),
            ("[sim.solverx]\na = 1\n", "sim.solverx"),
            ("[sim.contact]\nfriction = \"high\"\n", "friction"),
            ("[sensor]\nnoise = 1\n", "noise"),
            ("camera = 3\n", "camera"),
            ("random_radius_mm = -1.0\n", "random_radius_mm"),
        ] {
            let e = tenon_core::error::chain(&settings(text).unwrap_err());
            assert!(e.contains(needle), "{text:?}: {e}");
        }
    }
}
