//! `cargo bench --bench dem [-- --threads N --bed settled|agitated --steps N]`:
//! the same figures as `saltecs bench dem`, for those who reach for `cargo bench`.
//!
//! `cargo test` builds and runs this too (`test = true` in Cargo.toml), so that
//! it cannot break unnoticed: without the `--bench` argument that `cargo bench`
//! passes, it runs a smoke version instead, a few steps of the same code path
//! on the peer's beds carried in tests/fixtures/peer, and times nothing.

use std::path::Path;

use saltecs::bench::{self, PeerBed};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if !args.iter().any(|a| a == "--bench") {
        smoke();
        return;
    }
    let get = |flag: &str| args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)).cloned();
    let threads = get("--threads").map(|s| s.parse().expect("--threads N")).unwrap_or(1);
    let steps = get("--steps").map(|s| s.parse().expect("--steps N")).unwrap_or(20_000);
    let bed = match get("--bed").as_deref() {
        None | Some("settled") => PeerBed::Settled,
        Some("agitated") => PeerBed::Agitated,
        Some(b) => panic!("--bed {b}: expected settled or agitated"),
    };
    let peer = bench::find_peer_dir(None).unwrap_or_else(|e| panic!("{e}"));
    let b = bench::dem(&bench::PeerRun::new(&peer, bed), threads, steps, false).unwrap_or_else(|e| panic!("{e}"));
    println!("bench dem: bed {bed:?}, {} grains, {} steps, {threads} thread(s)", b.grains, b.steps);
    println!("mean contacts per grain {:.3}", b.mean_pair_contacts_per_grain);
    if let Some(m) = b.peak_memory_bytes {
        println!("peak memory {:.1} MiB", m as f64 / 1048576.0);
    }
    println!("particle_steps_per_s={:.4e}", b.particle_steps_per_s);
}

/// Under `cargo test`: both beds, one and two threads, the fewest steps
/// `bench::dem` takes (ten gas steps of ten particle steps); it checks that
/// the run happened and is sane, not how fast it was.
fn smoke() {
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/peer");
    for (bed, threads) in [(PeerBed::Settled, 1), (PeerBed::Agitated, 2)] {
        let b = bench::dem(&bench::PeerRun::new(&fixtures, bed), threads, 100, false).unwrap_or_else(|e| panic!("{e}"));
        println!(
            "bench dem smoke run (cargo test; `cargo bench` runs the benchmark): bed {bed:?}, {} grains, \
             {} steps, {threads} thread(s), {:.2} contacts per grain, {} pairs listed",
            b.grains, b.steps, b.mean_pair_contacts_per_grain, b.pairs
        );
        assert_eq!((b.grains, b.steps), (8000, 100), "{bed:?}");
        // A sanity check, not a pin: LAMMPS counts 3.4 contacts per grain in
        // the settled bed (../shared/peer/README.md); measured here after 100
        // steps, 3.22 (settled) and 1.84 (agitated, fluidising).
        let (lo, hi) = match bed {
            PeerBed::Settled => (2.5, 4.0),
            PeerBed::Agitated => (0.5, 4.0),
        };
        let c = b.mean_pair_contacts_per_grain;
        assert!(c > lo && c < hi, "{bed:?}: {c} contacts per grain: {b:?}");
        assert!(b.pairs >= b.grains, "{bed:?}: {} pairs in the list", b.pairs);
    }
    // `--against-one`: two rounds of all threads, one thread and two copies;
    // a sane report (each quartile triple in order, every figure positive), not a speed.
    // With `without`, the third call measures the lever instead of the ceiling.
    use saltecs_systems::par::Lever;
    let agitated = bench::PeerRun::new(&fixtures, PeerBed::Agitated);
    for without in [None, Some(Lever::Team), Some(Lever::Weights)] {
        let a = bench::dem_against_one(&agitated, 2, 200, without).unwrap_or_else(|e| panic!("{e}"));
        println!("bench dem --against-one smoke run: {a:?}");
        assert_eq!((a.grains, a.rounds), (8000, 2));
        assert!(a.all_rate > 0.0 && a.one_rate > 0.0, "{a:?}");
        let third = if without.is_some() { a.lever_quartiles } else { a.ceiling_quartiles };
        assert_eq!(
            (a.ceiling_quartiles.is_some(), a.lever_quartiles.is_some()),
            (without.is_none(), without.is_some())
        );
        for q in [a.speedup_quartiles, third.unwrap()] {
            assert!(q[0] > 0.0 && q[0] <= q[1] && q[1] <= q[2], "{a:?}");
        }
        assert!(a.phase_seconds.iter().any(|p| p.0 == "contacts" && p.1 > 0.0 && p.2 > 0.0), "{a:?}");
        assert!(Lever::Team.is_on() && Lever::Weights.is_on(), "the levers are back on after the run");
    }
    let e = bench::dem_against_one(&agitated, 1, 200, None).unwrap_err();
    assert!(e.contains("--threads is 1, at least 2"), "{e}");
}
