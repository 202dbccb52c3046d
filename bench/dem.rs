//! `cargo bench --bench dem [-- --threads N --bed settled|agitated --steps N]`:
//! the same figures as `saltecs bench dem`, for those who reach for `cargo bench`.

use saltecs::bench::{self, PeerBed};
use saltecs::components::scenario::Rebuild;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let get = |flag: &str| args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)).cloned();
    let threads = get("--threads").map(|s| s.parse().expect("--threads N")).unwrap_or(1);
    let steps = get("--steps").map(|s| s.parse().expect("--steps N")).unwrap_or(20_000);
    let bed = match get("--bed").as_deref() {
        None | Some("settled") => PeerBed::Settled,
        Some("agitated") => PeerBed::Agitated,
        Some(b) => panic!("--bed {b}: expected settled or agitated"),
    };
    let peer = bench::find_peer_dir(None).unwrap_or_else(|e| panic!("{e}"));
    let b = bench::dem(&peer, bed, threads, steps, Rebuild::WhenMoved).unwrap_or_else(|e| panic!("{e}"));
    println!("bench dem: bed {bed:?}, {} grains, {} steps, {threads} thread(s)", b.grains, b.steps);
    println!("mean contacts per grain {:.3}", b.mean_pair_contacts_per_grain);
    if let Some(m) = b.peak_memory_bytes {
        println!("peak memory {:.1} MiB", m as f64 / 1048576.0);
    }
    println!("particle_steps_per_s={:.4e}", b.particle_steps_per_s);
}
