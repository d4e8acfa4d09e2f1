//! The `driveline` binary: outputs, parameter handling, and clean failures on bad input.

use std::path::PathBuf;
use std::process::{Command, Output};

fn driveline(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_driveline")).args(args).output().expect("run driveline")
}

fn tmp(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("driveline-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// Fails with exit code 2, a message containing every `want`, and no panic.
fn assert_fails(out: &Output, want: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {err}");
    assert!(!err.contains("panicked"), "{err}");
    for w in want {
        assert!(err.contains(w), "`{w}` not in: {err}");
    }
}

#[test]
fn simulate_writes_the_documented_columns() {
    let out = driveline(&["simulate", "--step", "100", "--duration", "1", "--rate", "100"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    for col in [
        "t",
        "te",
        "engine_speed",
        "wheel_speed",
        "vehicle_speed",
        "accel",
        "jerk",
        "clutch_twist",
        "backlash_twist",
        "shaft_twist",
    ] {
        assert!(header.contains(&col), "missing {col}");
    }
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), 101);
    assert!((rows[100][0] - 1.0).abs() < 1e-12);
    assert_eq!(rows[50][1], 100.0);
}

#[test]
fn inputs_models_and_formats() {
    let csv = tmp("input.csv", "t,te\n0,50\n0.2,-20\n0.4,120\n");
    let linear = driveline(&["simulate", "--input", csv.to_str().unwrap(), "--duration", "0.5", "--linear"]);
    let nonlinear = driveline(&["simulate", "--input", csv.to_str().unwrap(), "--duration", "0.5"]);
    assert!(linear.status.success() && nonlinear.status.success());
    assert_ne!(linear.stdout, nonlinear.stdout);
    let filt = driveline(&["simulate", "--step", "200", "--filter", "0.8,3", "--duration", "1", "--format", "json"]);
    assert!(filt.status.success());
    let doc: serde_json::Value = serde_json::from_slice(&filt.stdout).unwrap();
    let te = doc["data"]["te"].as_array().unwrap();
    assert_eq!(te[0].as_f64(), Some(0.0));
    assert!(te[500].as_f64().unwrap() > 50.0 && te[500].as_f64().unwrap() < 200.0);
    let ramp = driveline(&["simulate", "--step", "100", "--ramp", "0.5", "--onset", "0.1", "--rate", "10"]);
    let text = String::from_utf8(ramp.stdout).unwrap();
    let te3: f64 = text.lines().nth(4).unwrap().split(',').nth(1).unwrap().parse().unwrap();
    assert!((te3 - 40.0).abs() < 1e-9, "{te3}");
    let out = tmp("out.csv", "");
    let to_file = driveline(&["simulate", "--step", "10", "--duration", "0.1", "--output", out.to_str().unwrap()]);
    assert!(to_file.status.success() && to_file.stdout.is_empty());
    assert!(std::fs::read_to_string(&out).unwrap().starts_with("t,te,"));
}

#[test]
fn params_round_trip_through_a_file() {
    let out = driveline(&["params", "--set", "Ks=12345", "--set", "alpha_bl=0.05"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("Ks") && text.contains("12345") && text.contains("[N*m/rad]"));
    let file = tmp("p.toml", &text);
    let again = driveline(&["params", "--params", file.to_str().unwrap()]);
    assert_eq!(String::from_utf8(again.stdout).unwrap(), text);
    // The same parameters change the simulation.
    let a = driveline(&["simulate", "--step", "50", "--duration", "0.5", "--params", file.to_str().unwrap()]);
    let b = driveline(&["simulate", "--step", "50", "--duration", "0.5"]);
    assert_ne!(a.stdout, b.stdout);
}

#[test]
fn bad_parameters_fail_cleanly() {
    assert_fails(&driveline(&["params", "--set", "Ks=-5"]), &["Ks", "> 0"]);
    assert_fails(&driveline(&["params", "--set", "beq=-0.1"]), &["beq", ">= 0"]);
    assert_fails(&driveline(&["params", "--set", "Jeq=inf"]), &["Jeq", "finite"]);
    assert_fails(&driveline(&["params", "--set", "Kfoo=1"]), &["unknown parameter", "Kfoo"]);
    assert_fails(&driveline(&["simulate", "--step", "1", "--set", "Jt=0"]), &["Jt", "> 0"]);
    let bad = tmp("bad.toml", "Cs = \"soft\"\n");
    assert_fails(&driveline(&["params", "--params", bad.to_str().unwrap()]), &["Cs"]);
    let broken = tmp("broken.toml", "Cs = = 3\n");
    assert_fails(&driveline(&["params", "--params", broken.to_str().unwrap()]), &["broken.toml"]);
    assert_fails(&driveline(&["params", "--params", "/nonexistent/p.toml"]), &["/nonexistent/p.toml"]);
}

#[test]
fn malformed_csv_fails_naming_the_line() {
    let cases = [
        ("noheader.csv", "0,1\n0.1,2\n", vec!["noheader.csv:1", "header"]),
        ("nonnum.csv", "t,te\n0,1\n0.1,abc\n", vec!["nonnum.csv:3", "abc"]),
        ("order.csv", "t,te\n0,1\n0.5,2\n0.2,3\n", vec!["order.csv:4", "does not increase"]),
        ("nan.csv", "t,te\n0,1\n0.1,NaN\n", vec!["nan.csv:3", "not finite"]),
        ("empty.csv", "", vec!["empty.csv", "empty"]),
    ];
    for (name, text, want) in cases {
        let path = tmp(name, text);
        assert_fails(&driveline(&["simulate", "--input", path.to_str().unwrap()]), &want);
    }
}

#[test]
fn bad_options_fail_cleanly() {
    assert_fails(&driveline(&["simulate"]), &["--step"]);
    assert_fails(&driveline(&["simulate", "--step", "1", "--duration", "-1"]), &["duration"]);
    assert_fails(&driveline(&["simulate", "--step", "1", "--rate", "0"]), &["rate"]);
    assert_fails(&driveline(&["simulate", "--step", "1", "--filter", "0,3"]), &["ZETA"]);
    assert_fails(&driveline(&["simulate", "--step", "1", "--filter", "abc"]), &["ZETA,OMEGA_N"]);
    assert_fails(&driveline(&["simulate", "--step", "nan"]), &["finite"]);
    assert_fails(&driveline(&["simulate", "--step", "1", "--substep", "0"]), &["substep"]);
}

#[test]
fn help_documents_every_flag() {
    let out = driveline(&["simulate", "--help"]);
    let text = String::from_utf8(out.stdout).unwrap();
    for flag in [
        "--step",
        "--input",
        "--onset",
        "--filter",
        "--ramp",
        "--duration",
        "--rate",
        "--linear",
        "--params",
        "--set",
        "--format",
        "--output",
    ] {
        assert!(text.contains(flag), "{flag} missing from --help");
    }
}

#[test]
fn paper_command_writes_figures_and_table() {
    let dir = std::env::temp_dir().join(format!("driveline-paper-{}", std::process::id()));
    let out = driveline(&["paper", "--out", dir.to_str().unwrap(), "--duration", "2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = String::from_utf8(out.stdout).unwrap();
    assert_eq!(
        table.lines().filter(|l| l.starts_with("| 3 ") || l.starts_with("| 4 ") || l.starts_with("| 5 ")).count(),
        6
    );
    for f in ["paper_fig3_50nm.csv", "paper_fig4_100nm.csv", "paper_fig5_400nm.csv", "paper_table.md"] {
        assert!(dir.join(f).exists(), "{f}");
    }
}

#[test]
fn simulate_through_the_compensator() {
    let out = driveline(&["simulate", "--step", "150", "--duration", "1", "--rate", "200", "--compensator"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let (te, cmd) =
        (header.iter().position(|c| *c == "te").unwrap(), header.iter().position(|c| *c == "command").unwrap());
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert!(rows.iter().all(|r| r[cmd] == 150.0));
    assert!(rows.iter().all(|r| (-100.0..=400.0).contains(&r[te])));
    assert!(rows.iter().any(|r| (r[te] - 150.0).abs() > 50.0), "the compensator shapes the torque");
    assert_fails(&driveline(&["simulate", "--step", "1", "--omega-b", "30"]), &["--compensator"]);
    assert_fails(&driveline(&["simulate", "--step", "1", "--compensator", "--linear"]), &["--linear"]);
    assert_fails(&driveline(&["simulate", "--step", "1", "--compensator", "--omega-b", "-3"]), &["omega_b"]);
    assert_fails(&driveline(&["simulate", "--step", "1", "--torque-limits", "5,1"]), &["torque_limits"]);
}

#[test]
fn identify_and_compensator_write_their_results() {
    let dir = std::env::temp_dir().join(format!("driveline-identify-{}", std::process::id()));
    let d = dir.to_str().unwrap();
    let out = driveline(&["identify", "--out", d, "--levels", "2", "--freqs", "1,5,12"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("templates.json")).unwrap()).unwrap();
    let freqs = json["frequencies"].as_array().unwrap();
    assert_eq!(freqs.len(), 3);
    assert_eq!(json["inputs"].as_array().unwrap().len(), 8);
    for f in freqs {
        assert_eq!(f["compensated"].as_array().unwrap().len(), 8);
        assert!(f["nichols"]["area_on"].as_f64().unwrap() < f["nichols"]["area_off"].as_f64().unwrap());
    }
    let png = std::fs::read(dir.join("templates_fig9.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(std::fs::read_to_string(dir.join("templates.md")).unwrap().contains("area reduction"));
    assert_fails(&driveline(&["identify", "--out", d, "--output", "torque"]), &["--output"]);
    assert_fails(&driveline(&["identify", "--out", d, "--freqs", "500"]), &["Nyquist"]);
    let out = driveline(&["compensator", "--out", d, "--scan", "40"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let md = std::fs::read_to_string(dir.join("compensator.md")).unwrap();
    assert!(md.contains("step 400 N·m") && md.contains("ωb scan"), "{md}");
}
