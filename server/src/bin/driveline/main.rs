//! `driveline`: command-line front end of the driveline library (simulate, params, paper).
//! Parsing and formatting only; every computation lives in the library.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, ValueEnum};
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
    /// driveline's acceleration under the same input).
    #[command(allow_negative_numbers = true)]
    Simulate(SimulateArgs),
    /// Print the effective parameter set as TOML with units (loadable with --params).
    Params(ParamArgs),
    /// Reproduce the paper's Figs. 3–5 (50, 100, 400 N·m tip-ins, linear vs nonlinear): write one
    /// CSV per figure and print the first-peak / settling / RMS-jerk table.
    Paper(PaperArgs),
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
    /// Physics worker threads shared by all batches (default: all cores).
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// Largest request or response message in MiB.
    #[arg(long, value_name = "MIB", default_value_t = 64)]
    max_message_mib: usize,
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
    #[arg(long, value_name = "S", default_value_t = 5.0)]
    duration: f64,
    /// Output samples per second [Hz].
    #[arg(long, value_name = "HZ", default_value_t = 1000.0)]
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
    let config = SimConfig {
        params,
        kind: if a.linear { ModelKind::Linear } else { ModelKind::Nonlinear },
        duration: a.duration,
        rate: a.rate,
        scheme,
        initial: None,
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

fn serve_cmd(a: &ServeArgs) -> Result<(), String> {
    if !(a.idle_timeout.is_finite() && a.idle_timeout > 0.0) {
        return Err(format!("--idle-timeout must be a positive number of seconds, got {}", a.idle_timeout));
    }
    if a.max_envs == 0 || a.max_message_mib == 0 || a.threads == Some(0) {
        return Err("--max-envs, --max-message-mib and --threads must be at least 1".into());
    }
    let defaults = driveline::service::ServeOptions::default();
    let opts = driveline::service::ServeOptions {
        listen: a.listen,
        max_envs: a.max_envs,
        idle_timeout: std::time::Duration::from_secs_f64(a.idle_timeout),
        threads: a.threads.unwrap_or(defaults.threads),
        max_message_bytes: a.max_message_mib << 20,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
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
