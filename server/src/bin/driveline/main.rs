//! `driveline`: command-line front end of the driveline library (simulate, params, paper,
//! compensator, identify, serve).
//! Parsing and formatting only; every computation lives in the library.

mod figure;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, ValueEnum};
use driveline::compensator::CompensatorConfig;
use driveline::input::InputProfile;
use driveline::integrator::Scheme;
use driveline::model::ModelKind;
use driveline::paper::{paper_table, run_paper_cases};
use driveline::params::DrivelineParams;
use driveline::sim::{SimConfig, simulate};

#[derive(Parser)]
#[command(name = "driveline", version, about = "Four-inertia nonlinear automotive driveline (Abass & Shenton 2010)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate an open-loop engine-torque input from rest and write one row per output sample.
    ///
    /// Columns (SI units): t [s], te [N·m], engine_speed, transmission_speed, coupling_speed,
    /// wheel_speed [rad/s], vehicle_speed [m/s], accel [m/s²], jerk [m/s³], clutch_twist,
    /// backlash_twist, shaft_twist [rad], shaft_torque [N·m], accel_rigid [m/s²] (the rigid
    /// driveline's acceleration under the same input), command [N·m] (the input; with
    /// --compensator `te` is the torque the compensator applied).
    #[command(allow_negative_numbers = true)]
    Simulate(SimulateArgs),
    /// Print the effective parameter set as TOML with units (loadable with --params).
    Params(ParamArgs),
    /// Reproduce the paper's Figs. 3–5 (50, 100, 400 N·m tip-ins, linear vs nonlinear): write one
    /// CSV per figure and print the first-peak / settling / RMS-jerk table.
    Paper(PaperArgs),
    /// How closely the plant follows its linear twin without and with the inverse-simulation
    /// compensator (RMS acceleration difference over the paper's tip-ins, the typical-input family
    /// and gap crossings), and the scan over ωb behind the default. Writes DIR/compensator.md and
    /// the traces of three cases (DIR/compensator_{step50,step400,gap}.csv).
    Compensator(CompensatorArgs),
    /// Identify the linear time-invariant equivalent over the paper's input set, without and with
    /// the compensator, and measure the QFT templates (area, covering radius) at each design
    /// frequency. Writes DIR/templates.json, DIR/templates.md and DIR/templates_fig9.png.
    Identify(IdentifyArgs),
    /// Serve the environments over gRPC (service driveline.v1.DrivelineEnv, with health checking
    /// and reflection). Prints `listening on ADDR`; SIGINT/SIGTERM shut it down gracefully.
    Serve(ServeArgs),
}

#[derive(Args)]
struct ServeArgs {
    /// Address to listen on (loopback by default; see the README before exposing it).
    #[arg(long, value_name = "ADDR:PORT", default_value = "127.0.0.1:50051")]
    listen: std::net::SocketAddr,
    /// Largest total number of environment instances over all batches.
    #[arg(long, value_name = "N", default_value_t = 1 << 20)]
    max_envs: usize,
    /// Free batches unused for this many seconds.
    #[arg(long, value_name = "S", default_value_t = 600.0)]
    idle_timeout: f64,
    /// Physics threads: a step runs on its own thread with up to N − 1 threads of a pool of N
    /// shared by all batches (default: all cores).
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// Threads of the async runtime that moves the calls' bytes and runs short steps inline
    /// (default: half the cores, at least one; see the README's performance notes).
    #[arg(long, value_name = "N")]
    io_threads: Option<usize>,
    /// Largest request or response message in MiB.
    #[arg(long, value_name = "MIB", default_value_t = 64)]
    max_message_mib: usize,
    /// Require `authorization: Bearer TOKEN` on every environment call, TOKEN being this file's
    /// content (surrounding whitespace ignored); clients send it from `DRIVELINE_AUTH_TOKEN`.
    #[arg(long, value_name = "FILE")]
    auth_token_file: Option<PathBuf>,
    /// Serve over TLS with this PEM certificate chain (with --tls-key); clients connect with
    /// `grpcs://HOST:PORT` (Python: DRIVELINE_TLS_CA names the CA file for a private CA).
    #[arg(long, value_name = "FILE.pem", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// The PEM private key of --tls-cert.
    #[arg(long, value_name = "FILE.pem", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
}

#[derive(Args)]
struct ParamArgs {
    /// TOML file of parameter overrides (flat `NAME = value`; optional `preset = "abass2010"`).
    #[arg(long, value_name = "FILE.toml")]
    params: Option<PathBuf>,
    /// Override one parameter, e.g. `--set Ks=12000` (repeatable; applied after --params).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    set: Vec<String>,
}

impl ParamArgs {
    fn resolve(&self) -> Result<DrivelineParams, String> {
        let mut p = DrivelineParams::default();
        if let Some(path) = &self.params {
            p.apply_toml_file(path).map_err(|e| e.to_string())?;
        }
        for s in &self.set {
            p.set_assignment(s).map_err(|e| e.to_string())?;
        }
        Ok(p)
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum Format {
    Csv,
    Json,
}

#[derive(Clone, Copy, ValueEnum)]
enum SchemeArg {
    /// Piecewise-exact exponential with located mode switches (default).
    Exact,
    /// The same without switch location (for accuracy studies).
    ExactNoEvents,
    /// Classic RK4 (stable only below about 0.235 ms).
    Rk4,
}

#[derive(Args)]
struct SimulateArgs {
    /// Step the engine torque from 0 to NM [N·m] at --onset.
    #[arg(long, value_name = "NM", conflicts_with = "input")]
    step: Option<f64>,
    /// Engine torque time series: CSV with header `t,te` (s, N·m), zero-order hold between rows.
    #[arg(long, value_name = "FILE.csv")]
    input: Option<PathBuf>,
    /// Time of the step or ramp start [s].
    #[arg(long, value_name = "S", default_value_t = 0.0)]
    onset: f64,
    /// Pass the step through the paper's pedal filter ωn²/(s²+2ζωn s+ωn²), e.g. `0.8,3.0`.
    #[arg(long, value_name = "ZETA,OMEGA_N", value_parser = parse_pair, requires = "step", conflicts_with = "ramp")]
    filter: Option<(f64, f64)>,
    /// Turn the step into a linear ramp lasting S seconds.
    #[arg(long, value_name = "S", requires = "step")]
    ramp: Option<f64>,
    /// Simulated time [s].
    #[arg(long, value_name = "S", default_value_t = driveline::sim::DEFAULT_DURATION)]
    duration: f64,
    /// Output samples per second [Hz].
    #[arg(long, value_name = "HZ", default_value_t = driveline::sim::DEFAULT_RATE)]
    rate: f64,
    /// Simulate the linearised twin (linear clutch Kcl and backlash Kbl springs).
    #[arg(long)]
    linear: bool,
    #[command(flatten)]
    params: ParamArgs,
    /// Output format.
    #[arg(long, value_enum, default_value = "csv")]
    format: Format,
    /// Write to FILE instead of standard output.
    #[arg(long, value_name = "FILE")]
    output: Option<PathBuf>,
    /// Integration scheme.
    #[arg(long, value_enum, default_value = "exact")]
    scheme: SchemeArg,
    /// Longest integration substep [s] (default: 1 ms for exact, 0.1 ms for rk4).
    #[arg(long, value_name = "S")]
    substep: Option<f64>,
    /// Drive the plant through the inverse-simulation compensator: the input is its command.
    #[arg(long, conflicts_with = "linear")]
    compensator: bool,
    /// The compensator's derivative-filter break frequency ωb [rad/s] (default 45).
    #[arg(long, value_name = "RAD_S", requires = "compensator")]
    omega_b: Option<f64>,
    /// Engine torque limits, e.g. `-100,400` [N·m]: the input is clipped into them (with
    /// --compensator they default to -100,400 and also clip its output).
    #[arg(long, value_name = "MIN,MAX", value_parser = parse_pair)]
    torque_limits: Option<(f64, f64)>,
}

#[derive(Args)]
struct CompensatorArgs {
    /// Directory for compensator.md.
    #[arg(long, value_name = "DIR", default_value = "results")]
    out: PathBuf,
    /// The compensator's ωb [rad/s].
    #[arg(long, value_name = "RAD_S", default_value_t = driveline::compensator::DEFAULT_OMEGA_B)]
    omega_b: f64,
    /// Break frequencies to scan [rad/s], comma-separated (empty: no scan).
    #[arg(long, value_name = "LIST", value_delimiter = ',', default_value = "10,20,30,38,40,45,48,50,60,80")]
    scan: Vec<f64>,
    #[command(flatten)]
    params: ParamArgs,
}

#[derive(Args)]
struct IdentifyArgs {
    /// Directory for templates.json, templates.md and templates_fig9.png.
    #[arg(long, value_name = "DIR", default_value = "results")]
    out: PathBuf,
    /// Grid levels per input range (amplitude 100–400 N·m, ζ 0.5912–1.2, ωn 2.6667–3.3832 rad/s):
    /// levels³ inputs.
    #[arg(long, value_name = "N", default_value_t = 3)]
    levels: usize,
    /// Design frequencies [rad/s], comma-separated.
    #[arg(long, value_name = "LIST", value_delimiter = ',', default_value = "0.5,1,2,5,12,15,18,20")]
    freqs: Vec<f64>,
    /// Signal the equivalent maps the engine-torque command to.
    #[arg(long, value_name = "SIGNAL", default_value = "wheel_speed")]
    output: String,
    /// Estimator: difference (default) or paper_hann (the paper's literal recipe).
    #[arg(long, value_name = "METHOD", default_value = "difference")]
    method: String,
    /// The compensator's ωb [rad/s].
    #[arg(long, value_name = "RAD_S", default_value_t = driveline::compensator::DEFAULT_OMEGA_B)]
    omega_b: f64,
    #[command(flatten)]
    params: ParamArgs,
}

#[derive(Args)]
struct PaperArgs {
    /// Directory for the figure CSVs and the table.
    #[arg(long, value_name = "DIR", default_value = "results")]
    out: PathBuf,
    /// Simulated time per case [s].
    #[arg(long, value_name = "S", default_value_t = 5.0)]
    duration: f64,
    #[command(flatten)]
    params: ParamArgs,
}

fn parse_pair(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once(',').ok_or_else(|| format!("expected ZETA,OMEGA_N, got `{s}`"))?;
    let num = |v: &str| v.trim().parse::<f64>().map_err(|_| format!("`{v}` is not a number"));
    Ok((num(a)?, num(b)?))
}

fn simulate_cmd(a: &SimulateArgs) -> Result<(), String> {
    let params = a.params.resolve()?;
    let input = match (&a.input, a.step) {
        (Some(path), _) => InputProfile::from_csv_file(path).map_err(|e| e.to_string())?,
        (None, Some(to)) => match (a.filter, a.ramp) {
            (Some((zeta, omega_n)), _) => InputProfile::Filtered { from: 0.0, to, onset: a.onset, zeta, omega_n },
            (None, Some(duration)) => InputProfile::Ramp { from: 0.0, to, onset: a.onset, duration },
            (None, None) => InputProfile::Step { from: 0.0, to, onset: a.onset },
        },
        (None, None) => return Err("give an input: --step NM or --input FILE.csv".into()),
    };
    let scheme = match a.scheme {
        SchemeArg::Exact => Scheme::Exact { substep: a.substep.unwrap_or(1e-3) },
        SchemeArg::ExactNoEvents => Scheme::ExactNoEvents { substep: a.substep.unwrap_or(1e-3) },
        SchemeArg::Rk4 => Scheme::Rk4 { substep: a.substep.unwrap_or(1e-4) },
    };
    let compensator = if a.compensator {
        let d = CompensatorConfig::default();
        let c = CompensatorConfig::new(a.omega_b.unwrap_or(d.omega_b), a.torque_limits.unwrap_or(d.limits));
        Some(c.map_err(|e| e.to_string())?)
    } else {
        None
    };
    let config = SimConfig {
        params,
        kind: if a.linear { ModelKind::Linear } else { ModelKind::Nonlinear },
        duration: a.duration,
        rate: a.rate,
        scheme,
        initial: None,
        compensator,
        torque_limits: a.torque_limits,
    };
    let traj = simulate(&config, &input).map_err(|e| e.to_string())?;
    let text = match a.format {
        Format::Csv => traj.to_csv(),
        Format::Json => traj.to_json() + "\n",
    };
    write_out(a.output.as_ref(), &text)
}

fn write_out(path: Option<&PathBuf>, text: &str) -> Result<(), String> {
    match path {
        Some(p) => std::fs::write(p, text).map_err(|e| format!("cannot write {}: {e}", p.display())),
        None => {
            use std::io::Write;
            let mut out = std::io::stdout().lock();
            // A closed pipe (e.g. `| head`) is not an error worth a message.
            match out.write_all(text.as_bytes()) {
                Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(format!("cannot write output: {e}")),
                _ => Ok(()),
            }
        }
    }
}

fn paper_cmd(a: &PaperArgs) -> Result<(), String> {
    let params = a.params.resolve()?;
    let results = run_paper_cases(&params, a.duration).map_err(|e| e.to_string())?;
    std::fs::create_dir_all(&a.out).map_err(|e| format!("cannot create {}: {e}", a.out.display()))?;
    for r in &results {
        let path = a.out.join(format!("paper_fig{}_{}nm.csv", r.case.figure, r.case.torque));
        write_out(Some(&path), &r.figure_csv())?;
    }
    let table = paper_table(&results);
    write_out(Some(&a.out.join("paper_table.md")), &table)?;
    print!("{table}");
    Ok(())
}

fn compensator_cmd(a: &CompensatorArgs) -> Result<(), String> {
    use driveline::compensator::study::{omega_b_scan, run_study, study_inputs, study_table, study_traces};
    let params = a.params.resolve()?;
    let cfg = CompensatorConfig::new(a.omega_b, CompensatorConfig::default().limits).map_err(|e| e.to_string())?;
    let inputs = study_inputs();
    let rows = run_study(&params, cfg, &inputs).map_err(|e| e.to_string())?;
    let mut text = format!(
        "RMS of a_nonlinear − a_linear over 5 s from rest (1 kHz samples), engine torque limits {} … {} N·m, ωb = {} rad/s:\n\n{}",
        cfg.limits.0,
        cfg.limits.1,
        cfg.omega_b,
        study_table(&rows)
    );
    if !a.scan.is_empty() {
        let scan = omega_b_scan(&params, &a.scan, cfg.limits, &inputs).map_err(|e| e.to_string())?;
        text += "\nωb scan (ratio with / without compensator over all inputs above):\n\n| ωb [rad/s] | worst ratio | mean ratio |\n|---|---|---|\n";
        for (wb, worst, mean) in scan {
            text += &format!("| {wb} | {worst:.3} | {mean:.3} |\n");
        }
    }
    std::fs::create_dir_all(&a.out).map_err(|e| format!("cannot create {}: {e}", a.out.display()))?;
    write_out(Some(&a.out.join("compensator.md")), &text)?;
    // Traces of a light and a heavy tip-in and the gap crossing, for the figures.
    for (file, k) in
        [("compensator_step50.csv", 0), ("compensator_step400.csv", 2), ("compensator_gap.csv", inputs.len() - 2)]
    {
        let csv = study_traces(&params, cfg, &inputs[k].input).map_err(|e| e.to_string())?;
        write_out(Some(&a.out.join(file)), &csv)?;
    }
    print!("{text}");
    Ok(())
}

fn identify_cmd(a: &IdentifyArgs) -> Result<(), String> {
    use driveline::compensator::study::template_study;
    use driveline::ident::FrfMethod;
    use driveline::templates::{IdentSettings, Output, paper_inputs};
    let params = a.params.resolve()?;
    if a.levels == 0 || a.levels > 20 {
        return Err(format!("--levels must be in 1..=20, got {}", a.levels));
    }
    let output = Output::parse(&a.output)
        .ok_or_else(|| format!("--output must be wheel_speed, vehicle_speed or accel, got `{}`", a.output))?;
    let method = FrfMethod::parse(&a.method)
        .ok_or_else(|| format!("--method must be difference or paper_hann, got `{}`", a.method))?;
    let cfg = CompensatorConfig::new(a.omega_b, CompensatorConfig::default().limits).map_err(|e| e.to_string())?;
    let settings = IdentSettings { output, method, ..Default::default() };
    let study = template_study(&params, cfg, paper_inputs(a.levels), a.freqs.clone(), settings)?;
    std::fs::create_dir_all(&a.out).map_err(|e| format!("cannot create {}: {e}", a.out.display()))?;
    let json = serde_json::to_string_pretty(&study.to_json()).map_err(|e| e.to_string())?;
    write_out(Some(&a.out.join("templates.json")), &(json + "\n"))?;
    let table = study.table();
    write_out(Some(&a.out.join("templates.md")), &table)?;
    figure::templates_png(&study, &a.out.join("templates_fig9.png"))?;
    print!("{table}");
    Ok(())
}

fn serve_cmd(a: &ServeArgs) -> Result<(), String> {
    if !(a.idle_timeout.is_finite() && a.idle_timeout > 0.0) {
        return Err(format!("--idle-timeout must be a positive number of seconds, got {}", a.idle_timeout));
    }
    if a.max_envs == 0 || a.max_message_mib == 0 || a.threads == Some(0) || a.io_threads == Some(0) {
        return Err("--max-envs, --max-message-mib, --threads and --io-threads must be at least 1".into());
    }
    let auth_token = match &a.auth_token_file {
        None => None,
        Some(path) => {
            let text =
                std::fs::read_to_string(path).map_err(|e| format!("--auth-token-file {}: {e}", path.display()))?;
            let token = text.trim();
            if token.is_empty() || !token.bytes().all(|b| b.is_ascii_graphic()) {
                return Err(format!(
                    "--auth-token-file {}: the token must be one word of printable ASCII",
                    path.display()
                ));
            }
            Some(token.to_owned())
        }
    };
    let read = |flag: &str, path: &PathBuf| {
        std::fs::read(path).map_err(|e| format!("{flag} {}: {e}", path.display())).and_then(|b| {
            if String::from_utf8_lossy(&b).contains("-----BEGIN") {
                Ok(b)
            } else {
                Err(format!("{flag} {}: not a PEM file", path.display()))
            }
        })
    };
    let tls = match (&a.tls_cert, &a.tls_key) {
        (Some(cert), Some(key)) => Some(driveline::service::TlsIdentity {
            cert_pem: read("--tls-cert", cert)?,
            key_pem: read("--tls-key", key)?,
        }),
        _ => None,
    };
    let defaults = driveline::service::ServeOptions::default();
    let opts = driveline::service::ServeOptions {
        listen: a.listen,
        max_envs: a.max_envs,
        idle_timeout: std::time::Duration::from_secs_f64(a.idle_timeout),
        threads: a.threads.unwrap_or(defaults.threads),
        max_message_bytes: a.max_message_mib << 20,
        auth_token,
        tls,
    };
    // Half the cores by default: the physics has its own pool. A lock-step stream keeps one
    // runtime thread busy; a second one on a 2-core machine mostly woke to steal the stream's
    // task and took a core from the step (N = 1024 stream 10–25 % slower with two than with
    // one; two concurrent N = 1024 streams 14 % faster with two).
    let io_threads = a.io_threads.unwrap_or_else(|| (defaults.threads / 2).max(1));
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(io_threads)
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the runtime: {e}"))?;
    runtime
        .block_on(driveline::service::serve(opts, driveline::service::shutdown_signal()))
        .map_err(|e| format!("serve {}: {e}", a.listen))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Simulate(a) => simulate_cmd(a),
        Command::Params(a) => a.resolve().map(|p| print!("{}", p.to_toml())),
        Command::Paper(a) => paper_cmd(a),
        Command::Compensator(a) => compensator_cmd(a),
        Command::Identify(a) => identify_cmd(a),
        Command::Serve(a) => serve_cmd(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(msg) => {
            eprintln!("error: {msg}");
            ExitCode::from(2)
        }
    }
}
