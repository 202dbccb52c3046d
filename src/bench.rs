//! Benchmarks that print figures (never timed tests).

use std::path::{Path, PathBuf};
use std::time::Instant;

use saltecs_components::scenario::*;
use saltecs_components::*;

use crate::scenario::{LoadedScenario, from_scenario};
use crate::sim::Simulation;
pub use saltecs_systems::par::HandOut;

/// Which peer bed the DEM benchmark starts from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PeerBed {
    /// `bed_settled.csv`: the bed at rest (enduring contacts, almost no rebuilds).
    Settled,
    /// `bed_agitated.csv`: its top 1.5 mm thrown about at up to 1 m/s.
    Agitated,
}

/// Finds `../shared/peer` from the working directory or from the source tree.
pub fn find_peer_dir(given: Option<&Path>) -> Result<PathBuf, String> {
    if let Some(p) = given {
        return Ok(p.to_path_buf());
    }
    let candidates = [PathBuf::from("../shared/peer"), Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/peer")];
    candidates
        .iter()
        .find(|p| p.join("bed_settled.csv").exists())
        .cloned()
        .ok_or_else(|| "cannot find the peer beds (../shared/peer/bed_settled.csv); pass --peer DIR".to_string())
}

/// The paper's contact parameters and step on the peer's 0.15 m x 0.35 m box.
pub fn peer_scene(bed_csv: &Path, rebuild: Rebuild) -> Result<LoadedScenario, String> {
    let s = Scenario {
        version: SCENARIO_VERSION,
        name: "bench-dem".into(),
        domain: Domain { width_m: 0.15, height_m: 0.35 },
        grains: Grains {
            diameter_m: 3.3e-4,
            density_kg_m3: 2650.0,
            bed_count: 8000,
            launched_count: 0,
            seed: 1,
            bed_csv: Some(bed_csv.display().to_string()),
            launch_height_m: 0.05,
            launch_velocity_m_s: (0.0, 0.0),
        },
        contact: ContactParams {
            stiffness_n_m: 1500.0,
            damping_n_s_m: Some(0.002),
            restitution: None,
            friction_coefficient: 0.4,
            tangential_damping_n_s_m: None,
            law: ContactLawKind::Linear,
            youngs_modulus_pa: None,
            poisson_ratio: None,
            reference_impact_speed_m_s: None,
        },
        bottom_wall: BottomWall::Smooth,
        top: TopBoundary::Reflective,
        time: TimeParams {
            particle_step_s: 2e-6,
            substeps_per_gas_step: 10,
            duration_s: 0.04,
            allow_above_tsuji_limit: false,
        },
        physics: Physics::default(),
        neighbour: Neighbour { skin_fraction: 0.2, rebuild, ..Neighbour::default() },
        gas: Gas::default(),
        output: Output::new("out/bench", 1.0),
    };
    from_scenario(s, PathBuf::new(), &[]).map_err(|e| e.to_string())
}

/// Peak resident memory of this process [bytes] (Linux `VmHWM`), if known.
pub fn peak_memory_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// CPU time this process has used, user plus system [s] (Linux `/proc/self/stat`,
/// in USER_HZ = 100 ticks), if known. Unlike wall time it does not grow when
/// other processes share the cores, so runs made side by side compare.
pub fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are the 14th and 15th fields.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let (u, s): (u64, u64) = (f.get(11)?.parse().ok()?, f.get(12)?.parse().ok()?);
    Some((u + s) as f64 / 100.0)
}

/// Figures of one DEM benchmark run.
#[derive(Clone, Debug)]
pub struct DemBench {
    /// MPI ranks the bed was split over (1: not split).
    pub ranks: usize,
    /// The slowest rank's time in the exchanges between ranks [s] (0: not split).
    pub exchange_s: f64,
    pub grains: usize,
    pub steps: u64,
    pub wall_s: f64,
    pub particle_steps_per_s: f64,
    pub mean_pair_contacts_per_grain: f64,
    pub pair_list_builds: u64,
    /// Pairs in the list at the end (within the cut-off plus skin; split
    /// over ranks, rank 0's, its ghosts' pairs included).
    pub pairs: usize,
    /// Wall time per phase [s] (split over ranks: rank 0's).
    pub phase_seconds: Vec<(&'static str, f64)>,
    pub peak_memory_bytes: Option<u64>,
    /// The thread chooser's calls on all threads, and its calls (None: one
    /// thread, or `fixed_pool`).
    pub chooser_calls: Option<(u64, u64)>,
    /// Where the threads' time went in the phases handed out (more than one
    /// thread; split over ranks: rank 0's).
    pub hand_out: Option<HandOut>,
}

/// The peer's bed as the DEM benchmarks set it up: the folder of its beds,
/// which bed, the rebuild policy, `sets` overriding fields of the peer's
/// scene (`path.to.field=value`, as `scenario --set`, after the bench's
/// own), and `copies` > 1 laying that many copies of the bed side by side
/// in a box as many times wider.
#[derive(Clone, Copy, Debug)]
pub struct PeerRun<'a> {
    pub peer: &'a Path,
    pub bed: PeerBed,
    pub rebuild: Rebuild,
    pub sets: &'a [String],
    pub copies: usize,
}

impl<'a> PeerRun<'a> {
    /// One copy of `bed` from `peer`, rebuilt when grains moved, no overrides.
    pub fn new(peer: &'a Path, bed: PeerBed) -> PeerRun<'a> {
        PeerRun { peer, bed, rebuild: Rebuild::WhenMoved, sets: &[], copies: 1 }
    }
}

/// Runs `steps` particle steps of the peer bed and measures them (setup
/// excluded). Under `mpirun` (a build with the `mpi` feature) the bed
/// is split over the ranks, and the figures are the whole bed's: every
/// rank's grains, the slowest rank's wall time. `fixed_pool` runs every
/// call on all threads, without the thread chooser.
pub fn dem(run: &PeerRun, threads: usize, steps: u64, fixed_pool: bool) -> Result<DemBench, String> {
    let mut sim = dem_simulation(run, threads)?;
    if fixed_pool {
        sim.set_pool_choice(crate::sim::PoolChoice::All);
    }
    // Sampled every 10 gas steps: each `advance` call enters the thread pool once.
    let chunks = steps.div_ceil(10 * sim.time_steps().substeps_per_gas_step as u64);
    let builds0 = sim.world.resource::<PairList>().builds;
    let mut contacts = 0.0;
    let start = Instant::now();
    HandOut::start();
    for _ in 0..chunks {
        sim.advance(10);
        contacts += counted_contacts(&sim);
    }
    let hand_out = HandOut::take();
    // The whole bed's figures (split over MPI ranks: every rank's grains and
    // memory, the slowest rank's wall time).
    let wall = crate::ranks::max(start.elapsed().as_secs_f64());
    let (n, contacts) = (crate::ranks::total_grains(&sim), crate::ranks::sum(contacts));
    let peak = crate::ranks::summed_memory(peak_memory_bytes());
    let done = sim.steps();
    let times = sim.world.resource::<PhaseTimes>();
    Ok(DemBench {
        ranks: crate::ranks::rank_and_size().1,
        exchange_s: crate::ranks::exchange_seconds(&sim),
        grains: n,
        steps: done,
        wall_s: wall,
        particle_steps_per_s: done as f64 * n as f64 / wall,
        // As LAMMPS's `contact/atom` summed over atoms / atoms: each pair counts for both grains.
        mean_pair_contacts_per_grain: 2.0 * contacts / chunks as f64 / n as f64,
        pair_list_builds: sim.world.resource::<PairList>().builds - builds0,
        pairs: sim.world.resource::<PairList>().len(),
        phase_seconds: Phase::ALL.iter().map(|&p| (p.name(), times.get(p))).filter(|p| p.1 > 0.0).collect(),
        peak_memory_bytes: peak,
        chooser_calls: sim.chooser_calls(),
        hand_out: (threads > 1).then_some(hand_out),
    })
}

/// The peer bed's simulation as the DEM benchmarks run it, with phase timing on.
fn dem_simulation(run: &PeerRun, threads: usize) -> Result<Simulation, String> {
    let PeerRun { peer, bed, rebuild, sets, copies } = *run;
    let file = match bed {
        PeerBed::Settled => "bed_settled.csv",
        PeerBed::Agitated => "bed_agitated.csv",
    };
    let one = peer_scene(&peer.join(file), rebuild)?;
    let copies = copies.max(1);
    let w = one.scenario.domain.width_m;
    let mut own = vec![format!("domain.width_m={}", w * copies as f64), format!("grains.bed_count={}", 8000 * copies)];
    own.extend_from_slice(sets);
    let sets = own;
    let scene = from_scenario(one.scenario.clone(), one.base_dir.clone(), &sets).map_err(|e| e.to_string())?;
    let bed0 = crate::init::initial_state(&one.scenario, &one.base_dir)?;
    let mut grains = Vec::with_capacity(bed0.len() * copies);
    for c in 0..copies {
        grains.extend(bed0.iter().map(|g| GrainState {
            id: g.id + (c * bed0.len()) as u32,
            pos: DVec2::new(g.pos.x + c as f64 * w, g.pos.y),
            ..*g
        }));
    }
    let mut sim = Simulation::new_in_process(&scene, &grains, threads)?;
    sim.world.insert_resource(PhaseTimes::default());
    Ok(sim)
}

/// Touching pairs now, each once, also when it is on two MPI ranks.
fn counted_contacts(sim: &Simulation) -> f64 {
    let (store, pairs) = (sim.world.resource::<GrainStore>(), sim.world.resource::<PairList>());
    saltecs_systems::contact::counted_contacts(store, pairs) as f64
}

/// Figures of `bench dem --against-one`: all threads against one, call by call.
#[derive(Clone, Debug)]
pub struct AgainstOne {
    pub grains: usize,
    pub threads: usize,
    /// Rounds: each one call of 10 gas steps on all threads, one on one
    /// thread, and one of `threads` one-thread copies at once.
    pub rounds: usize,
    /// Particle-steps per second on all threads and on one (each side's steps over its own wall time).
    pub all_rate: f64,
    pub one_rate: f64,
    /// Speed-up of all threads over one in each round: lower quartile, median, upper quartile.
    pub speedup_quartiles: [f64; 3],
    /// The machine's ceiling in each round: the work of `threads` independent
    /// one-thread copies run at once, over one thread's (no sharing, no
    /// synchronisation: what the cores give at all in those seconds); quartiles.
    /// (None with `without`: that side measures the lever instead.)
    pub ceiling_quartiles: Option<[f64; 3]>,
    /// `(speed-up - 1) / (ceiling - 1)` in each round: how much of what the
    /// other cores gave the copies the threads took; quartiles.
    pub share_quartiles: Option<[f64; 3]>,
    /// With `without`: the speed-up the lever gives all threads in each
    /// round (the call without it over the call with it); quartiles.
    pub lever_quartiles: Option<[f64; 3]>,
    /// One-way time of a cache line between two cores ([`line_transfer_s`],
    /// the median of nine batches every tenth round, counted for it and the nine after)
    /// [s]: quartiles over the rounds (None where it could not be measured
    /// once: two spinning threads did not get two cores).
    pub transfer_quartiles: Option<[f64; 3]>,
    /// Median speed-up of all threads over one in the rounds whose
    /// transfer was at or below the median, and in those above it.
    pub speedup_by_transfer: Option<(f64, f64)>,
    /// The same for the copies' ceiling (without `without`).
    pub ceiling_by_transfer: Option<(f64, f64)>,
    /// Wall time per phase [s] on all threads and on one.
    pub phase_seconds: Vec<(&'static str, f64, f64)>,
    /// Where the threads' time went in the calls on all threads, their
    /// particle steps and wall time [s].
    pub hand_out: HandOut,
    pub all_steps: u64,
    pub all_wall_s: f64,
}

/// The DEM benchmark on all `threads` against one thread and against the
/// machine's ceiling, in the same process and the same seconds. Each round
/// runs 10 gas steps on the simulation's pool, 10 on its one-thread pool
/// (the numbers are the same on either, so the bed goes on as one run), and
/// 10 on one thread in each of `threads` copies at once (the copies are
/// further simulations of the same bed, stepping only in these calls), in
/// an order that rotates from round to round. A VM whose speed swings by 2x
/// within minutes moves the three alike; separate runs, even alternating,
/// do not resolve that. Not under MPI.
///
/// With `without`, the third call of each round runs all threads with that
/// lever of the hand-out off instead of the copies: what the lever gives, in
/// the same seconds (a gain of a few percent that separate runs on this VM
/// cannot tell from its drift).
pub fn dem_against_one(
    run: &PeerRun,
    threads: usize,
    steps: u64,
    without: Option<saltecs_systems::par::Lever>,
) -> Result<AgainstOne, String> {
    use crate::sim::PoolChoice;
    if threads < 2 {
        return Err(format!("--against-one compares all threads with one: --threads is {threads}, at least 2"));
    }
    if crate::ranks::rank_and_size().1 > 1 {
        return Err("--against-one runs in one process, not under mpirun".into());
    }
    let mut sim = dem_simulation(run, threads)?;
    let mut others = (1..threads).map(|_| dem_simulation(run, 1)).collect::<Result<Vec<_>, _>>()?;
    let per_call = 10 * sim.time_steps().substeps_per_gas_step as u64;
    let rounds = steps.div_ceil(2 * per_call).max(2) as usize;
    let (mut wall, mut phases) = ([0.0f64; 2], [[0.0f64; Phase::ALL.len()]; 2]);
    let (mut speedup, mut ceiling, mut share, mut lever) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut transfer, mut last_transfer): (Vec<Option<f64>>, Option<f64>) = (Vec::new(), None);
    // Counted in the calls on all threads only.
    HandOut::start();
    HandOut::count(false);
    for round in 0..rounds {
        // [all threads, one thread, the copies at once] [s]
        let mut secs = [0.0; 3];
        // Every tenth round, before its calls (the spinners that leave
        // during it cost the first call a wake, whose side rotates): the
        // host moves the vCPUs over minutes, not seconds.
        if round % 10 == 0 {
            // The median of nine short batches: a batch that the host
            // interrupted (microseconds a hand-over) does not count, nor
            // one that ran out of patience (a spinner on the same core).
            let batches: Vec<f64> =
                (0..9).filter_map(|_| line_transfer_s(250, std::time::Duration::from_millis(20))).collect();
            last_transfer = (batches.len() >= 5).then(|| quartiles(batches)[1]);
        }
        transfer.push(last_transfer);
        for k in 0..3 {
            let side = (k + round) % 3;
            let t0 = Instant::now();
            if side < 2 {
                sim.set_pool_choice(if side == 0 { PoolChoice::All } else { PoolChoice::One });
                HandOut::count(side == 0);
                secs[side] = advance_timed(&mut sim, 10, &mut phases[side]);
                HandOut::count(false);
            } else if let Some(lever) = without {
                sim.set_pool_choice(PoolChoice::All);
                lever.set(false);
                sim.advance(10);
                lever.set(true);
                secs[2] = t0.elapsed().as_secs_f64();
            } else {
                sim.set_pool_choice(PoolChoice::One);
                std::thread::scope(|s| {
                    for o in others.iter_mut() {
                        s.spawn(|| o.advance(10));
                    }
                    sim.advance(10);
                });
                secs[2] = t0.elapsed().as_secs_f64();
            }
        }
        wall[0] += secs[0];
        wall[1] += secs[1];
        let up = secs[1] / secs[0];
        speedup.push(up);
        if without.is_some() {
            lever.push(secs[2] / secs[0]);
        } else {
            let top = threads as f64 * secs[1] / secs[2];
            ceiling.push(top);
            share.push((up - 1.0) / (top - 1.0));
        }
    }
    let n = sim.n_grains;
    let rate = |w: f64| (rounds as u64 * per_call) as f64 * n as f64 / w;
    // The rounds split at the median transfer: what the cores' distance does
    // to the threads, and to the copies, which share nothing.
    let measured: Vec<f64> = transfer.iter().flatten().copied().collect();
    let transfer_quartiles = (measured.len() == rounds).then(|| quartiles(measured.clone()));
    let by_transfer = |v: &[f64]| {
        let t = transfer_quartiles?[1];
        let half = |near: bool| {
            let x: Vec<f64> = v.iter().zip(&measured).filter(|(_, m)| (**m <= t) == near).map(|(x, _)| *x).collect();
            (!x.is_empty()).then(|| quartiles(x)[1])
        };
        Some((half(true)?, half(false)?))
    };
    Ok(AgainstOne {
        transfer_quartiles,
        speedup_by_transfer: by_transfer(&speedup),
        ceiling_by_transfer: if without.is_none() { by_transfer(&ceiling) } else { None },
        grains: n,
        threads,
        rounds,
        all_rate: rate(wall[0]),
        one_rate: rate(wall[1]),
        speedup_quartiles: quartiles(speedup),
        ceiling_quartiles: (without.is_none()).then(|| quartiles(ceiling)),
        share_quartiles: (without.is_none()).then(|| quartiles(share)),
        lever_quartiles: without.map(|_| quartiles(lever)),
        phase_seconds: Phase::ALL
            .iter()
            .enumerate()
            .map(|(k, &p)| (p.name(), phases[0][k], phases[1][k]))
            .filter(|p| p.1 > 0.0 || p.2 > 0.0)
            .collect(),
        hand_out: HandOut::take(),
        all_steps: rounds as u64 * per_call,
        all_wall_s: wall[0],
    })
}

/// One-way time of a cache line between two threads spinning on two cores
/// [s]: half the mean round trip of `trips` hand-overs of a counter on its
/// own line (each thread waits for the other's write, then writes). On
/// the 2-vCPU VM this ranged from 46 to 240 ns from one hour to the next (the
/// host places the vCPUs), and the threads' speed-up with it; the copies,
/// which share nothing, do not see it. None if it took longer than
/// `patience` (two threads on one core: each hand-over waits for a time
/// slice).
pub fn line_transfer_s(trips: u64, patience: std::time::Duration) -> Option<f64> {
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    #[repr(align(128))]
    struct Line(AtomicU64);
    let (flag, give_up) = (Line(AtomicU64::new(0)), AtomicBool::new(false));
    let both = std::sync::Barrier::new(2);
    std::thread::scope(|s| {
        s.spawn(|| {
            both.wait();
            for i in 0..trips {
                while flag.0.load(Ordering::Acquire) != 2 * i + 1 {
                    if give_up.load(Ordering::Relaxed) {
                        return;
                    }
                }
                flag.0.store(2 * i + 2, Ordering::Release);
            }
        });
        both.wait();
        let t0 = Instant::now();
        for i in 0..trips {
            flag.0.store(2 * i + 1, Ordering::Release);
            while flag.0.load(Ordering::Acquire) != 2 * i + 2 {
                if t0.elapsed() > patience {
                    give_up.store(true, Ordering::Relaxed);
                    return None;
                }
            }
        }
        Some(t0.elapsed().as_secs_f64() / trips as f64 / 2.0)
    })
}

/// Lower quartile, median and upper quartile (nearest rank) of a non-empty sample.
pub fn quartiles(mut v: Vec<f64>) -> [f64; 3] {
    v.sort_by(f64::total_cmp);
    let q = |f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
    [q(0.25), q(0.5), q(0.75)]
}

/// Figures of the gas benchmark for one model.
#[derive(Clone, Debug)]
pub struct GasBench {
    pub model: GasModel,
    pub cells: usize,
    /// Gas solve alone, empty channel: seconds per gas step per cell.
    pub seconds_per_step_per_cell: f64,
    /// Coupled peer bed: particle-steps per second and the share of wall time per phase.
    pub coupled_particle_steps_per_s: f64,
    pub coupled_phase_share: Vec<(&'static str, f64)>,
}

/// Times the gas solve of `model` on the paper's 75 x 100 grid, alone (empty
/// channel) and coupled to the peer's settled 8000-grain bed (paper steps).
pub fn gas(peer: &Path, model: GasModel, threads: usize, gas_steps: u64) -> Result<GasBench, String> {
    let mut scene = peer_scene(&peer.join("bed_settled.csv"), Rebuild::WhenMoved)?;
    let sets = [format!("physics.gas={model:?}"), "physics.magnus=false".into()];
    let with_gas = |s: &LoadedScenario, extra: &[String]| {
        let mut all = sets.to_vec();
        all.extend_from_slice(extra);
        crate::scenario::from_scenario(s.scenario.clone(), s.base_dir.clone(), &all).map_err(|e| e.to_string())
    };
    // Alone: no grains.
    let empty = with_gas(&scene, &["grains.bed_count=0".into(), "grains.bed_csv=none".into()])?;
    let mut sim = Simulation::new(&empty, &[], threads)?;
    sim.advance(5);
    sim.world.insert_resource(PhaseTimes::default());
    sim.advance(gas_steps);
    let cells = {
        let f = sim.world.resource::<GasField>();
        f.nx * f.ny
    };
    let gas_s = sim.world.resource::<PhaseTimes>().get(Phase::Gas);
    // Coupled.
    scene = with_gas(&scene, &[])?;
    let grains = crate::init::initial_state(&scene.scenario, &scene.base_dir)?;
    let mut sim = Simulation::new(&scene, &grains, threads)?;
    sim.advance(5);
    sim.world.insert_resource(PhaseTimes::default());
    let start = Instant::now();
    sim.advance(gas_steps);
    let wall = start.elapsed().as_secs_f64();
    let times = sim.world.resource::<PhaseTimes>();
    Ok(GasBench {
        model,
        cells,
        seconds_per_step_per_cell: gas_s / gas_steps as f64 / cells as f64,
        coupled_particle_steps_per_s: (gas_steps * sim.time_steps().substeps_per_gas_step as u64) as f64
            * sim.n_grains as f64
            / wall,
        coupled_phase_share: Phase::ALL
            .iter()
            .map(|&p| (p.name(), times.get(p) / wall))
            .filter(|p| p.1 > 0.0)
            .collect(),
    })
}

/// Figures of the coupled benchmark.
#[derive(Clone, Debug)]
pub struct CoupledBench {
    /// MPI ranks the bed was split over (1: not split; split, no probes run).
    pub ranks: usize,
    /// The slowest rank's time in the exchanges between ranks [s].
    pub exchange_s: f64,
    pub grains: usize,
    pub cells: usize,
    pub gas_steps: u64,
    pub wall_s: f64,
    pub particle_steps_per_s: f64,
    pub pair_list_builds: u64,
    pub phase_seconds: Vec<(&'static str, f64)>,
    pub peak_memory_bytes: Option<u64>,
    /// Grains more than a diameter above the bed surface when timing started.
    pub airborne_at_start: usize,
    /// With a lever to go without: the timed gas steps alternated, one with
    /// the lever and one without; each side's seconds.
    pub lever_sides: Option<LeverSides>,
}

/// [`coupled`]'s two sides when its timed gas steps alternate with and
/// without a lever (`par::Lever`): the same state, the same minutes, so the
/// machine's drift falls on both alike.
#[derive(Clone, Debug, PartialEq)]
pub struct LeverSides {
    /// Wall time of each side's gas steps [s]: with the lever, without.
    pub wall_s: [f64; 2],
    /// Each phase's seconds on each side: with the lever, without.
    pub phase_seconds: Vec<(&'static str, [f64; 2])>,
}

/// A paper-like coupled step: the scene (Case 1 by default) with `model` as
/// its gas, `scale` times wider (grains and gas columns scaled with it), all
/// built-in probes writing Parquet into a temporary folder; `warmup` gas
/// steps to get the splash going, then `gas_steps` timed. With `without`,
/// the timed gas steps alternate between the lever on and off (it is left
/// on), each side's seconds in [`CoupledBench::lever_sides`]; every lever
/// gives the same numbers, so the run is the same either way.
pub fn coupled(
    scene: &LoadedScenario,
    model: GasModel,
    threads: usize,
    scale: f64,
    warmup: u64,
    gas_steps: u64,
    without: Option<saltecs_systems::par::Lever>,
) -> Result<CoupledBench, String> {
    let (mut sim, out) = coupled_scene(scene, model, threads, scale, 0)?;
    sim.advance(warmup);
    let airborne = {
        let bed = sim.world.resource::<BedSurface>().y_m;
        let st = sim.world.resource::<GrainStore>();
        (0..st.len()).filter(|&k| st.is_own(k) && st.pos[k].y > bed + scene.scenario.grains.diameter_m).count()
    };
    let airborne = crate::ranks::sum(airborne as f64) as usize;
    sim.world.insert_resource(PhaseTimes::default());
    let builds0 = sim.world.resource::<PairList>().builds;
    let start = Instant::now();
    let lever_sides = match without {
        None => {
            sim.advance(gas_steps);
            None
        }
        Some(lever) => Some(alternate(&mut sim, lever, gas_steps)),
    };
    sim.flush_probes()?;
    let wall = crate::ranks::max(start.elapsed().as_secs_f64());
    let _ = std::fs::remove_dir_all(&out);
    let n = crate::ranks::total_grains(&sim);
    let peak = crate::ranks::summed_memory(peak_memory_bytes());
    let times = sim.world.resource::<PhaseTimes>();
    let cells = sim.world.get_resource::<GasField>().map_or(0, |f| f.nx * f.ny);
    Ok(CoupledBench {
        ranks: crate::ranks::rank_and_size().1,
        exchange_s: crate::ranks::exchange_seconds(&sim),
        grains: n,
        cells,
        gas_steps,
        wall_s: wall,
        particle_steps_per_s: (gas_steps * sim.time_steps().substeps_per_gas_step as u64) as f64 * n as f64 / wall,
        pair_list_builds: sim.world.resource::<PairList>().builds - builds0,
        phase_seconds: Phase::ALL.iter().map(|&p| (p.name(), times.get(p))).filter(|p| p.1 > 0.0).collect(),
        peak_memory_bytes: peak,
        airborne_at_start: airborne,
        lever_sides,
    })
}

/// [`coupled`]'s scene `scale` times wider, built with its probes writing
/// into a temporary folder (the `k`-th of this process's), not yet stepped.
fn coupled_scene(
    scene: &LoadedScenario,
    model: GasModel,
    threads: usize,
    scale: f64,
    k: usize,
) -> Result<(Simulation, PathBuf), String> {
    let s0 = &scene.scenario;
    let mut sets = vec![
        format!("physics.gas={model:?}"),
        format!("domain.width_m={}", s0.domain.width_m * scale),
        format!("grains.bed_count={}", (s0.grains.bed_count as f64 * scale).round()),
        // The generated lattice at any scale (a settled bed's CSV has one
        // size), and the bed of the benchmarks recorded before the scenes
        // started from settled beds, so that the figures stay comparable.
        "grains.bed_csv=none".into(),
        format!("grains.launched_count={}", (s0.grains.launched_count as f64 * scale).round()),
        "output.flush_interval_s=1e9".into(),
    ];
    if model == GasModel::SimplecKEpsilon {
        // The 2D gas keeps its cell size; the column has one column whatever the width.
        sets.push(format!("gas.nx={}", ((s0.gas.nx as f64 * scale).round() as u32).max(1)));
    }
    let scene = from_scenario(s0.clone(), scene.base_dir.clone(), &sets).map_err(|e| e.to_string())?;
    let grains = crate::init::initial_state(&scene.scenario, &scene.base_dir)?;
    let mut sim = Simulation::new_in_process(&scene, &grains, threads)?;
    let out = std::env::temp_dir().join(format!("saltecs-bench-coupled-{}-{k}", std::process::id()));
    if !crate::ranks::split() {
        // The tables a run writes, and so the stress sums its profiles read
        // (split over MPI ranks the benchmark runs without them).
        crate::output::create_run_dir(&out, true)?;
        let meta = crate::output::RunMetadata {
            scenario_ron: scene.text.clone(),
            seed: scene.scenario.grains.seed,
            branched_from: None,
        };
        crate::probes::add_builtin_probes(&mut sim, &scene.scenario, &out, &meta)?;
    }
    Ok((sim, out))
}

/// [`coupled_sizes`]'s figures: per size, its grains and its rate in each round.
#[derive(Clone, Debug, PartialEq)]
pub struct SizeRounds {
    /// The boxes' widths over the scene's.
    pub scales: Vec<f64>,
    pub grains: Vec<usize>,
    /// Gas steps each size takes a round.
    pub gas_steps: Vec<u64>,
    /// Particle-steps per second, `[size][round]`.
    pub rates: Vec<Vec<f64>>,
}

/// [`coupled`] at several sizes in one process, to compare their cost per
/// grain in the same minutes: every size built and warmed up `warmup` gas
/// steps, then `rounds` rounds in which each size in turn takes about the
/// same particle steps of all its grains (the largest one gas step, the
/// others as many more as they are smaller), each timed. This VM's speed
/// drifts by up to 1.6x between runs a minute apart, which separate runs
/// of each size take for a difference of size; here a slow minute falls on
/// one round of every size. Each size's first particle step of a round
/// finds its arrays out of the caches, which the largest one evicted: at
/// 8e3 grains about 2 MB, some tens of microseconds of a round's ~0.4 s.
pub fn coupled_sizes(
    scene: &LoadedScenario,
    model: GasModel,
    threads: usize,
    scales: &[f64],
    warmup: u64,
    rounds: usize,
) -> Result<SizeRounds, String> {
    if crate::ranks::split() {
        return Err("bench coupled with several --scale runs on one rank (no mpirun)".into());
    }
    if rounds == 0 {
        return Err("bench coupled: --rounds is 0; it must be at least 1".into());
    }
    if let Some(s) = scales.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
        return Err(format!("bench coupled: --scale is {s}; it must be a positive number"));
    }
    let mut sims = Vec::new();
    for (k, &scale) in scales.iter().enumerate() {
        let (mut sim, out) = coupled_scene(scene, model, threads, scale, k)?;
        sim.advance(warmup);
        sims.push((sim, out));
    }
    let largest = scales.iter().copied().fold(0.0, f64::max);
    let gas_steps: Vec<u64> = scales.iter().map(|s| ((largest / s).round() as u64).max(1)).collect();
    let grains: Vec<usize> = sims.iter().map(|(sim, _)| crate::ranks::total_grains(sim)).collect();
    let mut rates = vec![Vec::with_capacity(rounds); scales.len()];
    for _ in 0..rounds {
        for (k, (sim, _)) in sims.iter_mut().enumerate() {
            let start = Instant::now();
            sim.advance(gas_steps[k]);
            let wall = start.elapsed().as_secs_f64();
            let steps = gas_steps[k] * sim.time_steps().substeps_per_gas_step as u64;
            rates[k].push(steps as f64 * grains[k] as f64 / wall);
        }
    }
    for (sim, out) in &mut sims {
        sim.flush_probes()?;
        let _ = std::fs::remove_dir_all(&*out);
    }
    Ok(SizeRounds { scales: scales.to_vec(), grains, gas_steps, rates })
}

/// `sim.advance(gas_steps)`, timed: returns its wall seconds and adds each
/// phase's seconds in it to `phases` (in `Phase::ALL`'s order).
fn advance_timed(sim: &mut Simulation, gas_steps: u64, phases: &mut [f64; Phase::ALL.len()]) -> f64 {
    let before = sim.world.resource::<PhaseTimes>().clone();
    let t0 = Instant::now();
    sim.advance(gas_steps);
    let wall = t0.elapsed().as_secs_f64();
    let after = sim.world.resource::<PhaseTimes>();
    for (q, &p) in Phase::ALL.iter().enumerate() {
        phases[q] += after.get(p) - before.get(p);
    }
    wall
}

/// `gas_steps` gas steps, the even ones with `lever` on and the odd ones
/// with it off; each side's wall and phase seconds. Leaves the lever on.
fn alternate(sim: &mut Simulation, lever: saltecs_systems::par::Lever, gas_steps: u64) -> LeverSides {
    let mut wall_s = [0.0; 2];
    let mut phases = [[0.0; Phase::ALL.len()]; 2];
    for step in 0..gas_steps {
        let side = (step % 2) as usize;
        lever.set(side == 0);
        wall_s[side] += advance_timed(sim, 1, &mut phases[side]);
    }
    lever.set(true);
    let wall_s = wall_s.map(crate::ranks::max);
    let phase_seconds = Phase::ALL
        .iter()
        .enumerate()
        .map(|(k, p)| (p.name(), [phases[0][k], phases[1][k]]))
        .filter(|(_, s)| s[0] + s[1] > 0.0)
        .collect();
    LeverSides { wall_s, phase_seconds }
}
