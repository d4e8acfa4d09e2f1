//! The driveline parameter set, named by the paper's symbols, with validation and TOML I/O.
//!
//! One table (the `params!` invocation below) declares every parameter once: its field, default
//! (the paper's section VIII, preset `abass2010`), unit, validity rule and description. The struct,
//! name lookup, validation and the TOML writer are all generated from it, so they cannot drift apart.

use std::fmt::Write as _;
use std::path::Path;

use crate::error::ParamError;

/// What a parameter's value must satisfy besides being finite.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rule {
    /// Strictly positive (inertias, stiffnesses, masses, the ratio, the radius).
    Positive,
    /// Zero or positive (dampings, gaps, drag coefficients).
    NonNegative,
}

impl Rule {
    fn holds(self, v: f64) -> bool {
        match self {
            Rule::Positive => v > 0.0,
            Rule::NonNegative => v >= 0.0,
        }
    }

    /// The rule as a user reads it in an error message.
    pub fn describe(self) -> &'static str {
        match self {
            Rule::Positive => "must be > 0",
            Rule::NonNegative => "must be >= 0",
        }
    }
}

/// Static description of one parameter.
#[derive(Clone, Copy, Debug)]
pub struct ParamSpec {
    /// The paper's symbol, used in TOML files and `--set NAME=VALUE`.
    pub name: &'static str,
    /// SI unit.
    pub unit: &'static str,
    /// Value in the `abass2010` preset.
    pub default: f64,
    /// Validity rule (every value must also be finite).
    pub rule: Rule,
    /// One-line meaning.
    pub doc: &'static str,
}

macro_rules! params {
    ($( $field:ident = $default:expr, $unit:literal, $rule:ident, $doc:literal; )*) => {
        /// Physical parameters of the four-inertia driveline (SI units), named by the paper's symbols.
        ///
        /// `Default` is the paper's table (preset `abass2010`) with `Cd = 0.35` and `bco = 0`.
        #[allow(non_snake_case)]
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub struct DrivelineParams {
            $( #[doc = concat!($doc, " [", $unit, "] (default ", stringify!($default), ").")]
               pub $field: f64, )*
        }

        /// Every parameter in declaration order.
        pub const PARAM_SPECS: &[ParamSpec] = &[
            $( ParamSpec { name: stringify!($field), unit: $unit, default: $default,
                           rule: Rule::$rule, doc: $doc }, )*
        ];

        impl Default for DrivelineParams {
            fn default() -> Self {
                Self { $( $field: $default, )* }
            }
        }

        impl DrivelineParams {
            /// The value of the parameter called `name`, if there is one.
            pub fn get(&self, name: &str) -> Option<f64> {
                match name {
                    $( stringify!($field) => Some(self.$field), )*
                    _ => None,
                }
            }

            fn slot(&mut self, name: &str) -> Option<&mut f64> {
                match name {
                    $( stringify!($field) => Some(&mut self.$field), )*
                    _ => None,
                }
            }
        }
    };
}

params! {
    A = 3.0, "m^2", NonNegative, "Effective frontal area";
    be = 0.05, "N*m*s/rad", NonNegative, "Engine viscous damping";
    bt = 0.8, "N*m*s/rad", NonNegative, "Transmission viscous damping";
    beq = 5.6, "N*m*s/rad", NonNegative, "Equivalent wheel/chassis viscous damping";
    Ccl = 0.2, "N*m*s/rad", NonNegative, "Clutch damping";
    Cbl = 1.0, "N*m*s/rad", NonNegative, "Backlash damping (listed by the paper, unused by eq. 7)";
    Cs = 120.0, "N*m*s/rad", NonNegative, "Drive-shaft damping";
    Je = 0.3, "kg*m^2", Positive, "Engine inertia";
    Jt = 0.01, "kg*m^2", Positive, "Transmission inertia";
    Jco = 0.01, "kg*m^2", Positive, "Coupling inertia";
    Jeq = 140.0, "kg*m^2", Positive, "Equivalent inertia of wheels and vehicle at the wheel";
    Kcl = 527.12, "N*m/rad", Positive, "Clutch stiffness of the linearised model";
    Kbl = 10000.0, "N*m/rad", Positive, "Backlash stiffness of the linearised model";
    Ks = 10000.0, "N*m/rad", Positive, "Drive-shaft stiffness";
    M1cl = 10.0, "N*m/rad", Positive, "Clutch first-stage stiffness (|twist| <= alpha_cl)";
    M2cl = 527.12, "N*m/rad", Positive, "Clutch second-stage stiffness";
    M1bl = 0.0001, "N*m/rad", Positive, "Backlash stiffness inside the gap";
    M2bl = 10000.0, "N*m/rad", Positive, "Backlash contact stiffness";
    mv = 1200.0, "kg", Positive, "Vehicle mass (informational: Jeq is given directly)";
    mw = 60.0, "kg", Positive, "Wheel mass (informational: Jeq is given directly)";
    rw = 0.304, "m", Positive, "Wheel radius";
    tr = 13.873, "-", Positive, "Combined gearbox and final-drive ratio (first gear)";
    alpha_cl = 0.001, "rad", NonNegative, "Clutch first-stage half-width";
    alpha_bl = 0.0873, "rad", NonNegative, "Backlash half-gap (gap is 2*alpha_bl)";
    rho = 1.2, "kg/m^3", NonNegative, "Air density";
    Cd = 0.35, "-", NonNegative, "Aerodynamic drag coefficient (not in the paper's table)";
    bco = 0.0, "N*m*s/rad", NonNegative, "Coupling viscous damping (frictionless: 0)";
}

/// Names of the presets `DrivelineParams::preset` knows.
pub const PRESETS: &[&str] = &["abass2010"];

impl DrivelineParams {
    /// A named preset. `abass2010` is the paper's table (the default).
    pub fn preset(name: &str) -> Result<Self, ParamError> {
        match name {
            "abass2010" => Ok(Self::default()),
            _ => Err(ParamError::UnknownPreset(name.to_owned())),
        }
    }

    /// Sets one parameter by name and checks it against its rule.
    pub fn set(&mut self, name: &str, value: f64) -> Result<(), ParamError> {
        let spec = spec(name)?;
        check(spec, value)?;
        // `spec` succeeded, so the slot exists.
        if let Some(slot) = self.slot(name) {
            *slot = value;
        }
        Ok(())
    }

    /// Applies a `NAME=VALUE` assignment, as given to `--set`.
    pub fn set_assignment(&mut self, assignment: &str) -> Result<(), ParamError> {
        let (name, value) = assignment
            .split_once('=')
            .ok_or_else(|| ParamError::Syntax(format!("expected NAME=VALUE, got `{assignment}`")))?;
        let name = name.trim();
        spec(name)?;
        let value: f64 = value
            .trim()
            .parse()
            .map_err(|_| ParamError::NotANumber { name: name.to_owned(), value: value.trim().to_owned() })?;
        self.set(name, value)
    }

    /// Applies the overrides of a TOML document: flat `NAME = number` pairs, optionally with
    /// `preset = "abass2010"` first resetting every value to that preset.
    /// Applies all or nothing: on error `self` is unchanged.
    pub fn apply_toml(&mut self, text: &str) -> Result<(), ParamError> {
        let mut next = *self;
        let table: toml::Table = text.parse().map_err(|e: toml::de::Error| ParamError::Syntax(e.to_string()))?;
        if let Some(preset) = table.get("preset") {
            let name = preset.as_str().ok_or_else(|| ParamError::Syntax("`preset` must be a string".into()))?;
            next = Self::preset(name)?;
        }
        for (name, value) in &table {
            if name == "preset" {
                continue;
            }
            spec(name)?;
            let v = match value {
                toml::Value::Float(f) => *f,
                toml::Value::Integer(i) => *i as f64,
                other => {
                    return Err(ParamError::NotANumber { name: name.clone(), value: other.to_string() });
                }
            };
            next.set(name, v)?;
        }
        *self = next;
        Ok(())
    }

    /// Reads a TOML parameter file (see [`DrivelineParams::apply_toml`]) over `self`.
    pub fn apply_toml_file(&mut self, path: &Path) -> Result<(), ParamError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ParamError::Io { path: path.display().to_string(), message: e.to_string() })?;
        self.apply_toml(&text).map_err(|e| match e {
            ParamError::Syntax(m) => ParamError::Syntax(format!("{}: {m}", path.display())),
            other => other,
        })
    }

    /// Checks every value against its rule; the first violation names the parameter.
    pub fn validate(&self) -> Result<(), ParamError> {
        for spec in PARAM_SPECS {
            // Every spec names a field, so `get` always answers.
            check(spec, self.get(spec.name).unwrap_or(f64::NAN))?;
        }
        Ok(())
    }

    /// The parameter set as a TOML document with units and meanings as comments; it reads back
    /// through [`DrivelineParams::apply_toml`] to the same values.
    pub fn to_toml(&self) -> String {
        let mut out = String::from("# Driveline parameters (SI units); preset abass2010 = Abass & Shenton 2010\n");
        for spec in PARAM_SPECS {
            let v = self.get(spec.name).unwrap_or(f64::NAN);
            let _ = writeln!(out, "{:<9} = {:<12} # [{}] {}", spec.name, fmt_f64(v), spec.unit, spec.doc);
        }
        out
    }

    /// Combined vehicle mass reflected at the wheel, `(mv + mw) rw^2` [kg*m^2]; informational.
    pub fn translational_inertia(&self) -> f64 {
        (self.mv + self.mw) * self.rw * self.rw
    }

    /// Aerodynamic drag torque at the wheel, eq. (11) with the sign of motion:
    /// `Tl = ½ Cd ρ A rw³ ωw |ωw|` [N*m].
    #[inline]
    pub fn drag_torque(&self, omega_w: f64) -> f64 {
        self.drag_coefficient() * omega_w * omega_w.abs()
    }

    /// `½ Cd ρ A rw³` [N*m*s²/rad²], the factor of the drag law.
    #[inline]
    pub fn drag_coefficient(&self) -> f64 {
        0.5 * self.Cd * self.rho * self.A * self.rw.powi(3)
    }
}

/// The spec of the parameter called `name`.
pub fn spec(name: &str) -> Result<&'static ParamSpec, ParamError> {
    PARAM_SPECS.iter().find(|s| s.name == name).ok_or_else(|| ParamError::Unknown(name.to_owned()))
}

fn check(spec: &ParamSpec, value: f64) -> Result<(), ParamError> {
    if !value.is_finite() {
        return Err(ParamError::NotFinite { name: spec.name, value });
    }
    if !spec.rule.holds(value) {
        return Err(ParamError::Rule { name: spec.name, value, rule: spec.rule });
    }
    Ok(())
}

/// Shortest representation that reads back to the same f64, always with a decimal point.
fn fmt_f64(v: f64) -> String {
    let s = format!("{v:?}");
    if s.contains(['.', 'e', 'E']) || !v.is_finite() { s } else { format!("{s}.0") }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_paper_table_and_valid() {
        let p = DrivelineParams::default();
        p.validate().unwrap();
        assert_eq!(PARAM_SPECS.len(), 27);
        assert_eq!(p.Ks, 10000.0);
        assert_eq!(p.alpha_bl, 0.0873);
        assert_eq!(p.Cd, 0.35);
        assert_eq!(p.bco, 0.0);
        assert_eq!(DrivelineParams::preset("abass2010").unwrap(), p);
    }

    #[test]
    fn set_checks_rules_and_names() {
        let mut p = DrivelineParams::default();
        p.set_assignment("Ks=12000").unwrap();
        assert_eq!(p.Ks, 12000.0);
        let e = p.set_assignment("Ks=-1").unwrap_err().to_string();
        assert!(e.contains("Ks") && e.contains("> 0"), "{e}");
        let e = p.set_assignment("be=-0.1").unwrap_err().to_string();
        assert!(e.contains("be") && e.contains(">= 0"), "{e}");
        let e = p.set_assignment("Jeq=nan").unwrap_err().to_string();
        assert!(e.contains("Jeq") && e.contains("finite"), "{e}");
        let e = p.set_assignment("Kx=1").unwrap_err().to_string();
        assert!(e.contains("unknown parameter `Kx`"), "{e}");
        let e = p.set_assignment("Ks=abc").unwrap_err().to_string();
        assert!(e.contains("Ks") && e.contains("abc"), "{e}");
        assert!(p.set_assignment("Ks").is_err());
        // A failed set changes nothing.
        assert_eq!(p.Ks, 12000.0);
    }

    #[test]
    fn toml_round_trip() {
        let mut p = DrivelineParams::default();
        p.set("alpha_bl", 0.05).unwrap();
        p.set("Cd", 0.3).unwrap();
        let text = p.to_toml();
        let mut q = DrivelineParams::default();
        q.apply_toml(&text).unwrap();
        assert_eq!(p, q);
    }

    #[test]
    fn toml_errors_name_the_problem() {
        let mut p = DrivelineParams::default();
        assert!(p.apply_toml("Ks = 5000\nJe = 1").is_ok());
        assert_eq!(p.Ks, 5000.0);
        let e = p.apply_toml("Zz = 1").unwrap_err().to_string();
        assert!(e.contains("Zz"), "{e}");
        let e = p.apply_toml("Ks = \"stiff\"").unwrap_err().to_string();
        assert!(e.contains("Ks"), "{e}");
        let e = p.apply_toml("Jt = 0").unwrap_err().to_string();
        assert!(e.contains("Jt") && e.contains("> 0"), "{e}");
        let e = p.apply_toml("Ks = = 1").unwrap_err().to_string();
        assert!(e.contains("TOML") || e.contains("parse") || e.contains("expected"), "{e}");
        let e = p.apply_toml("preset = \"nope\"").unwrap_err().to_string();
        assert!(e.contains("nope"), "{e}");
    }
}
