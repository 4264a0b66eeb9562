//! Changed conditions for an evaluation (`tenon eval --shift FILE.toml`): how an agent holds
//! up when the cell is not the one it trained on.
//!
//! A shift file names only what it changes, in the sections of the formats a user already
//! writes:
//! - `[env]`: the training configuration's task keys (for example `hole_estimate_error_mm`,
//!   `[env.randomization]` ranges);
//! - `[sim.geometry]`, `[sim.compliance]`, `[sim.contact]`, `[sim.grasp]`: the probe scenario
//!   format's simulator sections (friction, stiffness, grasp offset and tilt, ...);
//! - `[sensor]`: the F/T sensor model (noise, bias, drift);
//! - `[camera]`: the simulated camera (`exposure_gain`, `exposure_jitter`, `noise`, `blur_px`,
//!   and its mounting).
//!
//! Tables merge key by key onto the evaluation's settings, and the result is validated as a
//! whole (every peg of both rows built on the shifted cell) before any episode runs. The keys
//! that the protocol's rows set themselves (`env.start_mode`, `sim.geometry.shape`,
//! `env.randomization.pegs`: use `--peg`) are refused rather than silently overridden.

use crate::cell::SimCellConfig;
use crate::env::{EnvConfig, PegInHoleEnv};
use crate::error::TaskError;

/// The sections a shift file may have, as its error message lists them.
const SECTIONS: &str =
    "[env], [sim.geometry], [sim.compliance], [sim.contact], [sim.grasp], [sensor] and [camera]";

/// Keys the protocol's rows set, and what to use instead.
const REFUSED: [(&str, &str); 3] = [
    (
        "env.start_mode",
        "each row sets its own starts (FT fixed, RT random)",
    ),
    (
        "sim.geometry.shape",
        "the rows set the shape (circular, rectangular)",
    ),
    ("env.randomization.pegs", "use --peg for another size"),
];

/// The settings of an evaluation under a shift.
#[derive(Debug, Clone, PartialEq)]
pub struct Shift {
    /// The task settings.
    pub env: EnvConfig,
    /// The simulated cell.
    pub cell: SimCellConfig,
    /// Every value the file sets, `("sim.contact.friction", "0.6")`, sorted by key: the record
    /// of what was shifted.
    pub changes: Vec<(String, String)>,
}

impl Shift {
    /// `env` and `cell` with the shift file `text` applied; a relative path in it (the plate's
    /// photograph) is taken from the working folder.
    pub fn apply(text: &str, env: &EnvConfig, cell: &SimCellConfig) -> Result<Self, TaskError> {
        Self::apply_in(text, env, cell, None)
    }

    /// [`Shift::apply`] for a shift file in folder `dir`: a relative path in it is taken from
    /// there.
    pub fn apply_in(
        text: &str,
        env: &EnvConfig,
        cell: &SimCellConfig,
        dir: Option<&std::path::Path>,
    ) -> Result<Self, TaskError> {
        let file: toml::Table =
            toml::from_str(text).map_err(|e| TaskError::because("shift file", e))?;
        Self::apply_table(&file, env, cell, dir)
    }

    /// [`Shift::apply_in`] for a shift file already parsed (`tenon train --shift` keeps the
    /// table in the run's configuration and applies it from there).
    pub fn apply_table(
        file: &toml::Table,
        env: &EnvConfig,
        cell: &SimCellConfig,
        dir: Option<&std::path::Path>,
    ) -> Result<Self, TaskError> {
        let bad = |m: String| TaskError::Shift(m);
        let mut changes = Vec::new();
        flatten("", file, &mut changes);
        changes.sort();
        if let Some((key, why)) = REFUSED.iter().find(|(k, _)| {
            changes
                .iter()
                .any(|(c, _)| c == k || c.starts_with(&format!("{k}.")))
        }) {
            return Err(bad(format!("`{key}` cannot be shifted: {why}")));
        }
        let mut out_env = env.clone();
        let mut out_cell = cell.clone();
        for (section, value) in file {
            let toml::Value::Table(table) = value else {
                return Err(bad(format!(
                    "`{section}` must be a table; a shift file has {SECTIONS}"
                )));
            };
            match section.as_str() {
                "env" => out_env = merged(&out_env, table, "env")?,
                "sim" | "sensor" | "camera" => {
                    crate::settings::merge_cell_section(&mut out_cell, section, value)
                        .map_err(|e| bad(format!("{e}; a shift file has {SECTIONS}")))?;
                }
                other => {
                    return Err(bad(format!(
                        "unknown section [{other}]; a shift file has {SECTIONS}"
                    )));
                }
            }
        }
        if let (Some(dir), Some(camera)) = (dir, out_cell.camera.as_mut()) {
            camera.appearance.resolve_relative_to(dir);
        }
        // The whole shifted cell, for both pegs: refused now, not at the first episode.
        for shape in [
            tenon_core::geometry::ShapeKind::Round,
            tenon_core::geometry::ShapeKind::Rectangular,
        ] {
            let mut c = out_cell.clone();
            c.sim.geometry.shape = shape;
            PegInHoleEnv::simulated(out_env.clone(), &c, 0)?;
        }
        Ok(Self {
            env: out_env,
            cell: out_cell,
            changes,
        })
    }
}

/// `base` with the keys of `over` merged in; unknown keys and bad values are errors naming
/// `section`.
fn merged<T>(base: &T, over: &toml::Table, section: &str) -> Result<T, TaskError>
where
    T: serde::Serialize + serde::de::DeserializeOwned,
{
    tenon_core::overrides::merged_in(base, over, section).map_err(TaskError::Shift)
}

/// Every leaf of `table` as `(dotted key, value)`.
fn flatten(prefix: &str, table: &toml::Table, out: &mut Vec<(String, String)>) {
    for (k, v) in table {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(t) => flatten(&key, t, out),
            other => out.push((key, other.to_string())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn apply(text: &str) -> Result<Shift, TaskError> {
        Shift::apply(text, &EnvConfig::default(), &SimCellConfig::default())
    }

    #[test]
    fn a_shift_changes_what_it_names_and_nothing_else() {
        let s = apply(
            "[env]\nhole_estimate_error_mm = [5.0, 5.0]\n\
             [sim.contact]\nfriction = 0.6\n\
             [sim.grasp]\noffset_mm = [0.5, 0.0, 0.0]\ntilt_rpy_deg = [0.5, 0.0, 0.0]\n\
             [camera]\nexposure_gain = 1.4\nnoise = 0.03\n",
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let (env, cell) = (EnvConfig::default(), SimCellConfig::default());
        assert_eq!(s.env.hole_estimate_error_mm, [5.0, 5.0]);
        assert_eq!(
            EnvConfig {
                hole_estimate_error_mm: env.hole_estimate_error_mm,
                ..s.env.clone()
            },
            env
        );
        assert!((s.cell.sim.contact.friction - 0.6).abs() < 1e-12);
        assert_eq!(s.cell.sim.grasp.offset_mm, [0.5, 0.0, 0.0]);
        assert_eq!(s.cell.sim.geometry, cell.sim.geometry);
        assert_eq!(s.cell.sim.compliance, cell.sim.compliance);
        assert_eq!(s.cell.sensor, cell.sensor);
        let cam = s.cell.camera.clone().unwrap_or_default();
        assert!((cam.exposure_gain - 1.4).abs() < 1e-12 && (cam.noise - 0.03).abs() < 1e-12);
        assert_eq!(cam.blur_px, cell.camera.clone().unwrap_or_default().blur_px);
        let keys: Vec<&str> = s.changes.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(
            keys,
            [
                "camera.exposure_gain",
                "camera.noise",
                "env.hole_estimate_error_mm",
                "sim.contact.friction",
                "sim.grasp.offset_mm",
                "sim.grasp.tilt_rpy_deg",
            ]
        );
        // An empty file is no shift at all.
        let none = apply("").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((none.env, none.cell), (env, cell));
    }

    #[test]
    fn a_bad_shift_is_refused_with_the_key_that_is_wrong() {
        for (text, says) in [
            ("[sim.contact]\nfriciton = 0.3\n", "friciton"),
            ("[sim.solver]\nmax_iterations = 3\n", "[sim.solver]"),
            ("[robot]\nhost = \"x\"\n", "[robot]"),
            ("friction = 0.3\n", "`friction` must be a table"),
            ("[env]\nstart_mode = \"random\"\n", "env.start_mode"),
            ("[sim.geometry]\nshape = \"round\"\n", "sim.geometry.shape"),
            ("[sim.contact]\nfriction = -0.2\n", "friction"),
            ("[camera]\nexposure_gain = 0.0\n", "exposure_gain"),
            (
                "[env]\nhole_estimate_error_mm = \"far\"\n",
                "hole_estimate_error_mm",
            ),
            ("[sim.geometry]\npeg_radius_mm = 10.2\n", "peg"),
            ("[sim.contact\n", "TOML"),
        ] {
            let err = apply(text)
                .err()
                .map(|e| tenon_core::error::chain(&e))
                .unwrap_or_default();
            assert!(
                err.to_lowercase().contains(&says.to_lowercase()),
                "{text:?} gave {err:?}"
            );
        }
    }
}
