//! Engine-torque input profiles: step, ramp, the paper's filtered step, and CSV time series.

use std::path::Path;

use crate::error::InputError;

/// An engine-torque command as a function of time [N·m].
#[derive(Clone, Debug, PartialEq)]
pub enum InputProfile {
    /// `te` for all t.
    Constant(f64),
    /// `from` before `onset` [s], `to` from `onset` on.
    Step { from: f64, to: f64, onset: f64 },
    /// Linear from `from` at `onset` to `to` at `onset + duration`, held after.
    Ramp { from: f64, to: f64, onset: f64, duration: f64 },
    /// A step from `from` to `to` at `onset` passed through the paper's pedal filter
    /// `ωn² / (s² + 2ζωn s + ωn²)` (section V: ζ ∈ [0.5912, 1.2], ωn ∈ [2.6667, 3.3832] rad/s).
    Filtered { from: f64, to: f64, onset: f64, zeta: f64, omega_n: f64 },
    /// Zero-order hold of `(t, te)` rows with strictly increasing t ≥ 0: each value holds from its
    /// row's time to the next row's; 0 N·m before the first row, the last value after it.
    Table(Vec<(f64, f64)>),
}

impl InputProfile {
    /// Checks the profile's numbers (finite, durations and filter constants positive).
    pub fn validate(&self) -> Result<(), InputError> {
        let bad = |what: &str| Err(InputError::Invalid(what.to_owned()));
        let finite = |vals: &[f64]| vals.iter().all(|v| v.is_finite());
        match *self {
            InputProfile::Constant(te) if !te.is_finite() => bad("torque must be finite"),
            InputProfile::Step { from, to, onset } if !finite(&[from, to, onset]) || onset < 0.0 => {
                bad("step torques must be finite and the onset a finite time >= 0")
            }
            InputProfile::Ramp { from, to, onset, duration } => {
                if !finite(&[from, to, onset, duration]) || onset < 0.0 || duration <= 0.0 {
                    bad("ramp torques must be finite, the onset >= 0 and the duration > 0")
                } else {
                    Ok(())
                }
            }
            InputProfile::Filtered { from, to, onset, zeta, omega_n } => {
                if !finite(&[from, to, onset, zeta, omega_n]) || onset < 0.0 {
                    bad("filtered step: torques and onset must be finite, onset >= 0")
                } else if zeta <= 0.0 || omega_n <= 0.0 {
                    bad("filter: ZETA and OMEGA_N must be > 0")
                } else {
                    Ok(())
                }
            }
            InputProfile::Table(ref rows) => {
                if rows.is_empty() {
                    return bad("table has no rows");
                }
                for (i, w) in rows.windows(2).enumerate() {
                    if w[1].0.partial_cmp(&w[0].0) != Some(std::cmp::Ordering::Greater) {
                        return Err(InputError::Invalid(format!("row {}: time does not increase", i + 2)));
                    }
                }
                if rows.iter().any(|&(t, te)| !t.is_finite() || !te.is_finite() || t < 0.0) {
                    return bad("table values must be finite with times >= 0");
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// Engine torque [N·m] at time `t` [s] (right-continuous at jumps).
    pub fn value(&self, t: f64) -> f64 {
        match *self {
            InputProfile::Constant(te) => te,
            InputProfile::Step { from, to, onset } => {
                if t < onset {
                    from
                } else {
                    to
                }
            }
            InputProfile::Ramp { from, to, onset, duration } => {
                let s = ((t - onset) / duration).clamp(0.0, 1.0);
                from + (to - from) * s
            }
            InputProfile::Filtered { from, to, onset, zeta, omega_n } => {
                if t < onset {
                    from
                } else {
                    from + (to - from) * second_order_step(zeta, omega_n, t - onset)
                }
            }
            InputProfile::Table(ref rows) => {
                // Index of the last row with time <= t.
                match rows.partition_point(|&(rt, _)| rt <= t) {
                    0 => 0.0,
                    k => rows[k - 1].1,
                }
            }
        }
    }

    /// Times in `(0, t_end)` where the torque or its slope jumps; integration pieces end there.
    pub fn breakpoints(&self, t_end: f64) -> Vec<f64> {
        let mut out: Vec<f64> = match *self {
            InputProfile::Constant(_) => vec![],
            InputProfile::Step { onset, .. } | InputProfile::Filtered { onset, .. } => vec![onset],
            InputProfile::Ramp { onset, duration, .. } => vec![onset, onset + duration],
            InputProfile::Table(ref rows) => rows.iter().map(|r| r.0).collect(),
        };
        out.retain(|&t| t > 0.0 && t < t_end);
        out
    }

    /// Parses a CSV time series: a header `t,te` (seconds, N·m), then one `t,te` row per line.
    /// Blank lines are skipped. Errors name `source_name` and the line.
    pub fn from_csv(text: &str, source_name: &str) -> Result<Self, InputError> {
        let src = || source_name.to_owned();
        let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
        let (_, header) = lines.next().ok_or_else(|| InputError::Empty { source_name: src() })?;
        let cols: Vec<String> =
            header.trim_start_matches('\u{feff}').split(',').map(|c| c.trim().to_ascii_lowercase()).collect();
        if cols != ["t", "te"] {
            return Err(InputError::Header { source_name: src(), found: header.trim().to_owned() });
        }
        let mut rows: Vec<(f64, f64)> = Vec::new();
        for (i, line) in lines {
            let line_no = i + 1;
            let err = |message: String| InputError::Line { source_name: src(), line: line_no, message };
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            if fields.len() != 2 {
                return Err(err(format!("expected 2 fields `t,te`, got {}", fields.len())));
            }
            let num = |name: &str, s: &str| -> Result<f64, InputError> {
                let v: f64 = s.parse().map_err(|_| err(format!("{name} `{s}` is not a number")))?;
                if v.is_finite() { Ok(v) } else { Err(err(format!("{name} `{s}` is not finite"))) }
            };
            let t = num("t", fields[0])?;
            let te = num("te", fields[1])?;
            if t < 0.0 {
                return Err(err(format!("time {t} is negative")));
            }
            if let Some(&(prev, _)) = rows.last() {
                if t <= prev {
                    return Err(err(format!("time {t} does not increase (previous row: {prev})")));
                }
            }
            rows.push((t, te));
        }
        if rows.is_empty() {
            return Err(InputError::Empty { source_name: src() });
        }
        Ok(InputProfile::Table(rows))
    }

    /// Reads a CSV file (see [`InputProfile::from_csv`]).
    pub fn from_csv_file(path: &Path) -> Result<Self, InputError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| InputError::Io { path: path.display().to_string(), message: e.to_string() })?;
        Self::from_csv(&text, &path.display().to_string())
    }
}

/// Unit-step response of `ωn² / (s² + 2ζωn s + ωn²)` and its time derivative at `tau` ≥ 0.
pub fn second_order_step_state(zeta: f64, omega_n: f64, tau: f64) -> (f64, f64) {
    let wt = omega_n * tau;
    if (zeta - 1.0).abs() < 1e-6 {
        let e = (-wt).exp();
        (1.0 - e * (1.0 + wt), omega_n * wt * e)
    } else if zeta < 1.0 {
        let root = (1.0 - zeta * zeta).sqrt();
        let (sin, cos) = (root * wt).sin_cos();
        let e = (-zeta * wt).exp();
        (1.0 - e * (cos + zeta / root * sin), omega_n / root * e * sin)
    } else {
        let root = (zeta * zeta - 1.0).sqrt();
        let (s1, s2) = (-(zeta - root), -(zeta + root));
        let (e1, e2) = ((s1 * wt).exp(), (s2 * wt).exp());
        (1.0 + (s2 * e1 - s1 * e2) / (s1 - s2), omega_n * (e1 - e2) / (2.0 * root))
    }
}

/// Unit-step response of `ωn² / (s² + 2ζωn s + ωn²)` at time `tau` ≥ 0.
pub fn second_order_step(zeta: f64, omega_n: f64, tau: f64) -> f64 {
    let wt = omega_n * tau;
    if (zeta - 1.0).abs() < 1e-6 {
        1.0 - (-wt).exp() * (1.0 + wt)
    } else if zeta < 1.0 {
        let root = (1.0 - zeta * zeta).sqrt();
        let wd = root * wt;
        1.0 - (-zeta * wt).exp() * (wd.cos() + zeta / root * wd.sin())
    } else {
        let root = (zeta * zeta - 1.0).sqrt();
        let (s1, s2) = (-(zeta - root), -(zeta + root));
        1.0 + (s2 * (s1 * wt).exp() - s1 * (s2 * wt).exp()) / (s1 - s2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filter_response_starts_flat_and_settles() {
        for zeta in [0.5912, 0.9, 1.0, 1.0000001, 1.2] {
            for wn in [2.6667, 3.3832] {
                assert!(second_order_step(zeta, wn, 0.0).abs() < 1e-12);
                let h = 1e-6;
                assert!(second_order_step(zeta, wn, h) < 1e-9, "slope at 0 must be 0");
                assert!((second_order_step(zeta, wn, 20.0) - 1.0).abs() < 1e-6);
                // Satisfies y'' + 2ζωn y' + ωn² y = ωn² (finite differences at t = 0.7 s).
                let t = 0.7;
                let h = 1e-4;
                let y = |t| second_order_step(zeta, wn, t);
                let d1 = (y(t + h) - y(t - h)) / (2.0 * h);
                let d2 = (y(t + h) - 2.0 * y(t) + y(t - h)) / (h * h);
                let res = d2 + 2.0 * zeta * wn * d1 + wn * wn * y(t) - wn * wn;
                assert!(res.abs() < 1e-4, "zeta {zeta}: residual {res}");
            }
        }
    }

    #[test]
    fn table_is_a_zero_order_hold() {
        let p = InputProfile::from_csv("t,te\n0,10\n0.5,20\n\n1.0,-5\n", "x.csv").unwrap();
        assert_eq!(p.value(0.0), 10.0);
        assert_eq!(p.value(0.49), 10.0);
        assert_eq!(p.value(0.5), 20.0);
        assert_eq!(p.value(3.0), -5.0);
        assert_eq!(p.breakpoints(2.0), vec![0.5, 1.0]);
        let late = InputProfile::from_csv("t,te\n0.2,10\n", "x.csv").unwrap();
        assert_eq!(late.value(0.1), 0.0);
    }

    #[test]
    fn csv_errors_name_the_line() {
        let cases = [
            ("", "empty"),
            ("time,torque\n0,1\n", "header"),
            ("t,te\n", "empty"),
            ("t,te\n0,1\n0.1,abc\n", "x.csv:3"),
            ("t,te\n0,1\n0.1\n", "x.csv:3"),
            ("t,te\n0,1\n0.5,2\n0.4,3\n", "x.csv:4"),
            ("t,te\n0,1\n0.5,2\n0.5,3\n", "does not increase"),
            ("t,te\n0,NaN\n", "x.csv:2"),
            ("t,te\n0,inf\n", "not finite"),
            ("t,te\n-1,3\n", "negative"),
        ];
        for (text, want) in cases {
            let e = InputProfile::from_csv(text, "x.csv").unwrap_err().to_string();
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }

    #[test]
    fn profiles_validate() {
        assert!(InputProfile::Filtered { from: 0.0, to: 1.0, onset: 0.0, zeta: 0.0, omega_n: 1.0 }.validate().is_err());
        assert!(InputProfile::Ramp { from: 0.0, to: 1.0, onset: 0.0, duration: 0.0 }.validate().is_err());
        assert!(InputProfile::Step { from: 0.0, to: f64::NAN, onset: 0.0 }.validate().is_err());
        assert!(InputProfile::Step { from: 0.0, to: 1.0, onset: 0.5 }.validate().is_ok());
        let r = InputProfile::Ramp { from: 0.0, to: 100.0, onset: 1.0, duration: 2.0 };
        assert_eq!(r.value(2.0), 50.0);
        assert_eq!(r.breakpoints(10.0), vec![1.0, 3.0]);
    }
}
