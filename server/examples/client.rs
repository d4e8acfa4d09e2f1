//! A gRPC client in Rust: creates a batch on a running `driveline serve`, steps it with the
//! pass-through controller (engine torque = driver demand) for one episode and prints the mean
//! episode reward and the median round trip of one `Step` call (the latency figure of
//! `make bench-perf`).
//!
//! ```sh
//! driveline serve &                     # listens on 127.0.0.1:50051
//! cargo run --release -p driveline --example client -- http://127.0.0.1:50051 TipIn-v0 64
//! ```

use driveline::client::RoundTrips;
use driveline::proto as pb;

#[tokio::main(flavor = "current_thread")]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let addr = args.next().unwrap_or_else(|| "http://127.0.0.1:50051".into());
    let task = args.next().unwrap_or_else(|| "TipIn-v0".into());
    let n: u32 = args.next().map_or(Ok(64), |s| s.parse())?;

    let address = addr.strip_prefix("http://").unwrap_or(&addr);
    let mut client = driveline::channel::connect(address, None, std::time::Duration::from_secs(10)).await?;
    let created = client
        .create_batch(pb::CreateBatchRequest { task: task.clone(), num_envs: n, seed: Some(0), config: None })
        .await?
        .into_inner();
    let spec = created.spec.ok_or("no spec")?;
    let names: Vec<String> =
        spec.observation.ok_or("no observation spec")?.channels.into_iter().map(|c| c.name).collect();
    let demand = names.iter().position(|c| c == "demand").ok_or("task has no demand channel")?;
    let map = spec.action_mapping.ok_or("no action mapping")?;
    let d = names.len();

    let mut obs = client
        .reset(pb::ResetRequest { batch_id: created.batch_id.clone(), ..Default::default() })
        .await?
        .into_inner()
        .observations
        .ok_or("no observations")?
        .data;
    let mut total = 0.0;
    let mut rtt = Vec::with_capacity(spec.episode_steps as usize);
    let mut trips = RoundTrips::new();
    for _ in 0..spec.episode_steps {
        // Pass-through: command the driver's demand, as an action in [-1, 1].
        let actions: Vec<f32> = obs
            .chunks(d)
            .map(|row| {
                let te = f64::from(row[demand]);
                (2.0 * (te - map.torque_min) / (map.torque_max - map.torque_min) - 1.0) as f32
            })
            .collect();
        let start = std::time::Instant::now();
        let request = pb::StepRequest {
            batch_id: created.batch_id.clone(),
            actions: Some(pb::Tensor { shape: vec![n, 1], data: actions, ..Default::default() }),
            ..Default::default()
        };
        // Short round trips are awaited polling the socket rather than asleep.
        let step = trips.wait(client.step(request)).await?.into_inner();
        rtt.push(start.elapsed().as_secs_f64());
        total += step.rewards.iter().sum::<f64>();
        obs = step.observations.ok_or("no observations")?.data;
    }
    client.close_batch(pb::CloseBatchRequest { batch_id: created.batch_id }).await?;
    rtt.sort_by(f64::total_cmp);
    let median_us = rtt.get(rtt.len() / 2).map_or(f64::NAN, |t| t * 1e6);
    println!(
        "{task}: {n} envs, {} steps, pass-through mean episode reward {:.3}; median step round trip {median_us:.1} us (server {addr})",
        spec.episode_steps,
        total / f64::from(n)
    );
    Ok(())
}
