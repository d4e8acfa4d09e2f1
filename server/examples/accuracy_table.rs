//! Accuracy and cost of the integration schemes against the independent reference solution.
//!
//! `cargo run --release -p driveline --example accuracy_table`
//!
//! Error: max over the validation cases of max|accel − accel_ref| / max|accel_ref|, on the record
//! sampled at 1 kHz (or at 1/h where the substep h is longer than 1 ms). Cost: wall time per
//! 10 ms control period of one instance, on this machine, single thread.

use std::time::Instant;

use driveline::cases::validation_cases;
use driveline::integrator::Scheme;
use driveline::params::DrivelineParams;
use driveline::reference::{ReferenceOptions, reference_solution};
use driveline::sim::{SimConfig, simulate};

fn main() {
    let params = DrivelineParams::default();
    let cases = validation_cases();
    let refs: Vec<_> = cases
        .iter()
        .map(|c| {
            let (r, stats) =
                reference_solution(&params, c.kind, &c.input, c.duration, 1000.0, None, ReferenceOptions::default())
                    .expect("reference");
            eprintln!("reference {} ({:?}): {stats:?}", c.name, c.kind);
            r
        })
        .collect();
    let schemes = [
        Scheme::Exact { substep: 10e-3 },
        Scheme::Exact { substep: 5e-3 },
        Scheme::Exact { substep: 2e-3 },
        Scheme::Exact { substep: 1e-3 },
        Scheme::Exact { substep: 0.5e-3 },
        Scheme::ExactNoEvents { substep: 1e-3 },
        Scheme::ExactNoEvents { substep: 0.1e-3 },
        Scheme::ExactNoEvents { substep: 0.01e-3 },
        Scheme::Rk4 { substep: 0.2e-3 },
        Scheme::Rk4 { substep: 0.1e-3 },
        Scheme::Rk4 { substep: 0.05e-3 },
        Scheme::Rk4 { substep: 0.02e-3 },
    ];
    println!("| scheme | substep [ms] | worst accel error [% of peak] | worst case | cost [µs per 10 ms period] |");
    println!("|---|---|---|---|---|");
    for scheme in schemes {
        let h = scheme.substep();
        let rate = if h > 1e-3 { 1.0 / h } else { 1000.0 };
        let stride = (1000.0 / rate).round() as usize;
        let mut worst = (0.0, "-");
        for (case, r) in cases.iter().zip(&refs) {
            let cfg = SimConfig { kind: case.kind, duration: case.duration, rate, scheme, ..Default::default() };
            let tr = simulate(&cfg, &case.input).expect("simulate");
            let a = tr.column("accel").unwrap();
            let peak = r.iter().fold(0.0_f64, |m, s| m.max(s.accel.abs()));
            let err = a.iter().enumerate().map(|(i, v)| (v - r[i * stride].accel).abs()).fold(0.0, f64::max);
            if err / peak > worst.0 {
                worst = (err / peak, case.name);
            }
        }
        // Cost: the whole validation set stepped in 10 ms periods, repeated.
        let integrators: Vec<_> =
            cases.iter().map(|c| scheme.build(driveline::model::Driveline::new(params, c.kind).unwrap())).collect();
        let reps = 3;
        let start = Instant::now();
        let mut periods = 0usize;
        for _ in 0..reps {
            for (case, integ) in cases.iter().zip(&integrators) {
                let mut x = driveline::model::State::zeros();
                let n = (case.duration / 0.01).round() as usize;
                for k in 0..n {
                    let te = case.input.value((k as f64 + 0.5) * 0.01);
                    integ.advance(&mut x, 0.01, te);
                    periods += 1;
                }
                std::hint::black_box(&x);
            }
        }
        let cost = start.elapsed().as_secs_f64() / periods as f64 * 1e6;
        let label = match scheme {
            Scheme::Exact { .. } => "exact + event location",
            Scheme::ExactNoEvents { .. } => "exact, no event location",
            Scheme::Rk4 { .. } => "classic RK4",
        };
        println!("| {label} | {} | {:.1e} | {} | {:.2} |", h * 1e3, worst.0 * 100.0, worst.1, cost);
    }
}
