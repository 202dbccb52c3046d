//! `saltecs settle`: pour a scene's bed grains in at random, let them come to
//! rest under gravity and write the bed as a CSV that a scene can start from
//! (`grains.bed_csv`).
//!
//! Why: the generated bed ([`crate::init::generate_bed`], a hex lattice 1.02 d
//! apart with 1% jitter) is close to a perfect lattice, which on a smooth wall
//! has a zero-energy "gear" mode (rows counter-rotating, the bed rolling along
//! the wall; the model has no rolling resistance): in Case 1 the grains at the
//! wall slide at 0.8 m/s. A bed poured at random and settled is disordered, and
//! its contact network cannot roll without slipping somewhere.

use std::io::Write;
use std::path::{Component, Path, PathBuf};
use std::time::Instant;

use saltecs_components::scenario::GasModel;
use saltecs_components::{DVec2, DemParams, GrainState, GrainStore};

use crate::init::{Rng, check_overlaps, deep_overlaps};
use crate::scenario::{LoadedScenario, from_scenario};
use crate::sim::Simulation;

/// When a poured bed counts as at rest. All three must hold at every gas step
/// for `window_s` of simulated time without a break.
#[derive(Clone, Copy, Debug)]
pub struct RestCriterion {
    /// Every grain's speed `|v|` and its surface speed `|omega| d/2` below this [m/s].
    pub max_speed_m_s: f64,
    /// Total kinetic energy (translation and rotation) below this fraction of its peak during the pour.
    pub max_ke_fraction: f64,
    /// How long both must hold without a break [s].
    pub window_s: f64,
}

impl Default for RestCriterion {
    /// 1e-4 m/s is 2e-3 sqrt(g d) for the paper's grains and the jitter the
    /// paper's tangential dashpot leaves (README, known limits); 1e-10 of the
    /// peak energy is an r.m.s. speed about 1e-5 of the impact speed; 0.02 s
    /// is 10000 particle steps, 100 periods of a grain on its contact springs.
    fn default() -> Self {
        RestCriterion { max_speed_m_s: 1e-4, max_ke_fraction: 1e-10, window_s: 0.02 }
    }
}

impl RestCriterion {
    /// The criterion in words (the command's output and its error say it so).
    pub fn describe(&self) -> String {
        format!(
            "every grain's |v| and |omega| d/2 below {:e} m/s and kinetic energy below {:e} of its peak, \
             held at every gas step for {} s",
            self.max_speed_m_s, self.max_ke_fraction, self.window_s
        )
    }
}

/// How to settle a scene.
#[derive(Clone, Debug)]
pub struct SettleOptions {
    /// The CSV to write.
    pub out: PathBuf,
    /// Replace an existing file.
    pub force: bool,
    /// Worker threads for the force loops.
    pub threads: usize,
    /// Most simulated time [s]; the settle fails if the bed is not at rest by then.
    pub max_time_s: f64,
    pub criterion: RestCriterion,
    /// Print a line to stderr every 0.1 s of simulated time.
    pub progress: bool,
}

impl SettleOptions {
    pub fn new(out: impl Into<PathBuf>) -> SettleOptions {
        SettleOptions {
            out: out.into(),
            force: false,
            threads: 1,
            max_time_s: 3.0,
            criterion: RestCriterion::default(),
            progress: false,
        }
    }
}

/// What a settle reached.
#[derive(Clone, Debug)]
pub struct SettleSummary {
    pub grains: usize,
    /// When the rest criterion began to hold (and held from then on) [s].
    pub rest_s: f64,
    /// Simulated time at the end: `rest_s` + the criterion's window [s].
    pub simulated_s: f64,
    pub particle_steps: u64,
    pub wall_s: f64,
    /// The largest of every grain's `|v|` and `|omega| d/2` at the end [m/s].
    pub max_speed_m_s: f64,
    /// Kinetic energy at the end over its peak.
    pub ke_fraction: f64,
    /// Peak kinetic energy during the pour [J].
    pub peak_ke_j: f64,
    /// Bed surface ([`saltecs_systems::measure::measure_bed`]) [m].
    pub bed_surface_m: f64,
    /// Solid fraction of the bed (the maximum of the smoothed profile that the bed surface uses).
    pub solid_fraction: f64,
    /// Grain-grain contacts per grain (overlapping pairs x 2 / grains).
    pub contacts_per_grain: f64,
    /// Grains touching the bottom wall.
    pub wall_grains: usize,
    /// The deepest overlap, grain-grain or grain-wall, over the smaller diameter.
    pub deepest_overlap_frac: f64,
    /// Height of the layer the grains were poured into [m] (from d/2 up).
    pub pour_top_m: f64,
    pub criterion: RestCriterion,
    /// Where the bed was written.
    pub out: PathBuf,
}

/// The solid fraction of the poured layer: disks of diameter d cover this
/// fraction of the layer's area (a packed bed: about 0.8). Loose enough that
/// random placement finds room fast and every grain falls freely for a while.
const POUR_FRACTION: f64 = 0.2;
/// The densest pour when the domain is too low for [`POUR_FRACTION`].
const MAX_POUR_FRACTION: f64 = 0.35;
/// Least distance between poured centres, in diameters.
const POUR_SPACING: f64 = 1.1;

/// The scene that settles: the scene's grains, domain, gravity, wall, steps and
/// contact law, but no gas (a bed at rest in still air), no launched grains
/// (they are not part of the bed) and no tangential dashpot: with the paper's
/// `eta_t = eta` at the paper's step the rotational modes of grains with
/// several contacts are damped beyond their explicit stable range and the pile
/// keeps jittering near 1e-4 m/s per grain (README, known limits); with
/// `eta_t = 0` (what the LAMMPS peer runs) it comes fully to rest.
pub fn settling_scene(scene: &LoadedScenario) -> Result<LoadedScenario, String> {
    let mut s = scene.scenario.clone();
    s.physics.gas = GasModel::None;
    s.physics.magnus = false;
    s.physics.fluid_torque = false;
    s.contact.tangential_damping_n_s_m = Some(0.0);
    s.grains.launched_count = 0;
    s.grains.bed_csv = None;
    if s.physics.gravity_m_s2 <= 0.0 {
        return Err(format!(
            "settle needs gravity to pour the bed: physics.gravity_m_s2 is {}",
            s.physics.gravity_m_s2
        ));
    }
    from_scenario(s, scene.base_dir.clone(), &[]).map_err(|e| e.to_string())
}

/// The scene's `grains.bed_count` grains placed at random (the scene's seed),
/// at least 1.1 d apart, in a loose layer above the wall (solid fraction 0.2
/// of disks; denser, up to 0.35, when the domain is too low), at rest.
/// Ids run from 0, as the generated bed's do.
pub fn pour(scene: &LoadedScenario) -> Result<(Vec<GrainState>, f64), String> {
    let s = &scene.scenario;
    let d = s.grains.diameter_m;
    let w = s.domain.width_m;
    let n = s.grains.bed_count as usize;
    let area = n as f64 * std::f64::consts::PI * d * d / 4.0;
    let lo = 0.5 * d + 0.05 * d;
    let room = s.domain.height_m - 2.0 * d - lo;
    let mut depth = area / (w * POUR_FRACTION);
    if depth > room {
        if area / (w * room) > MAX_POUR_FRACTION {
            return Err(format!(
                "the domain is too low to pour {n} grains into: they need a layer {:.4e} m deep at solid fraction \
                 {MAX_POUR_FRACTION} (domain.height_m = {} m; at least {:.4e} m needed)",
                area / (w * MAX_POUR_FRACTION),
                s.domain.height_m,
                area / (w * MAX_POUR_FRACTION) + lo + 2.0 * d
            ));
        }
        depth = room;
    }
    let hi = lo + depth;
    let min_dist = POUR_SPACING * d;
    // Cells at least `min_dist` wide: a new centre needs checking only against the 3 x 3 around it.
    let nx = ((w / min_dist).floor() as usize).max(1);
    let ny = ((depth / min_dist).floor() as usize).max(1);
    let (cw, ch) = (w / nx as f64, depth / ny as f64);
    let mut cells: Vec<Vec<usize>> = vec![Vec::new(); nx * ny];
    let mut rng = Rng::new(s.grains.seed);
    let mut out: Vec<GrainState> = Vec::with_capacity(n);
    for k in 0..n {
        let mut placed = false;
        for _attempt in 0..100_000 {
            let p = DVec2::new(rng.range(0.0, w), rng.range(lo, hi));
            let cx = ((p.x / cw) as usize).min(nx - 1);
            let cy = (((p.y - lo) / ch) as usize).min(ny - 1);
            let free = (cy.saturating_sub(1)..=(cy + 1).min(ny - 1)).all(|y| {
                [nx - 1, 0, 1].iter().all(|&o| {
                    cells[y * nx + (cx + o) % nx].iter().all(|&j| {
                        let mut dx = out[j].pos.x - p.x;
                        dx -= w * (dx / w).round();
                        dx * dx + (out[j].pos.y - p.y).powi(2) >= min_dist * min_dist
                    })
                })
            });
            if free {
                cells[cy * nx + cx].push(k);
                out.push(GrainState {
                    id: k as u32,
                    pos: p,
                    vel: DVec2::ZERO,
                    omega: 0.0,
                    diameter_m: d,
                    fixed: false,
                });
                placed = true;
                break;
            }
        }
        if !placed {
            return Err(format!("found no free place for grain {k} of {n} in the pour layer ({lo:.4e} to {hi:.4e} m)"));
        }
    }
    Ok((out, hi))
}

/// Pours the scene's bed grains ([`pour`]), steps the [`settling_scene`] until
/// `criterion` holds or `max_time_s` passes, and returns the grains at rest
/// with what was reached. Does not write anything.
pub fn settle_grains(
    scene: &LoadedScenario,
    threads: usize,
    max_time_s: f64,
    criterion: RestCriterion,
    progress: bool,
) -> Result<(Vec<GrainState>, SettleSummary), String> {
    let t0 = Instant::now();
    let settle = settling_scene(scene)?;
    let (poured, pour_top_m) = pour(&settle)?;
    let mut sim = Simulation::new(&settle, &poured, threads)?;
    let gas_step_s = settle.scenario.time.gas_step_s();
    let (mut peak, mut held_since): (f64, Option<f64>) = (0.0, None);
    let mut longest_held = 0.0f64;
    let mut next_report = 0.1;
    let (speed, ke_fraction) = loop {
        sim.try_advance(1).map_err(|f| format!("the settle failed: {f}"))?;
        let t = sim.time_s();
        let ke = sim.kinetic_energy_j();
        peak = peak.max(ke);
        let (speed, _) = fastest(sim.world.resource::<GrainStore>());
        let frac = if peak > 0.0 { ke / peak } else { 1.0 };
        if speed < criterion.max_speed_m_s && frac < criterion.max_ke_fraction {
            let since = *held_since.get_or_insert(t);
            longest_held = longest_held.max(t - since);
            if t - since >= criterion.window_s - 0.5 * gas_step_s {
                break (speed, frac);
            }
        } else {
            held_since = None;
        }
        if progress && t >= next_report {
            eprintln!("settle: t = {t:.2} s, fastest grain {speed:.3e} m/s, kinetic energy {frac:.3e} of its peak");
            next_report += 0.1;
        }
        if t >= max_time_s {
            let store = sim.world.resource::<GrainStore>();
            let (_, k) = fastest(store);
            return Err(format!(
                "the bed did not come to rest within {max_time_s} s of simulated time (settle --max-time). The \
                 criterion: {}. Reached at {t:.4} s: fastest grain {speed:.3e} m/s (grain {} at y = {:.4e} m), \
                 kinetic energy {frac:.3e} of its peak {peak:.3e} J; the longest time both held was {longest_held:.4} s",
                criterion.describe(),
                store.id[k],
                store.pos[k].y,
            ));
        }
    };
    let rest_s = held_since.expect("the loop ends only while the criterion holds");
    let params = sim.world.resource::<DemParams>().clone();
    let bed = saltecs_systems::measure::measure_bed(sim.world.resource::<GrainStore>(), &params, sim.time_s());
    let grains = sim.snapshot();
    let w = settle.scenario.domain.width_m;
    let (pairs, worst) = deep_overlaps(&grains, w, 0.0);
    let wall = grains.iter().filter(|g| g.pos.y < 0.5 * g.diameter_m);
    let wall_grains = wall.clone().count();
    let wall_deepest = wall.map(|g| (0.5 * g.diameter_m - g.pos.y) / g.diameter_m).fold(0.0, f64::max);
    // The bed must be one the scene itself accepts as its bed CSV.
    check_overlaps(&scene.scenario, &grains)
        .map_err(|e| format!("the settled bed is not a valid initial state: {e}"))?;
    let summary = SettleSummary {
        grains: grains.len(),
        rest_s,
        simulated_s: sim.time_s(),
        particle_steps: sim.steps(),
        wall_s: t0.elapsed().as_secs_f64(),
        max_speed_m_s: speed,
        ke_fraction,
        peak_ke_j: peak,
        bed_surface_m: bed.y_m,
        solid_fraction: bed.phi_bed,
        contacts_per_grain: 2.0 * pairs as f64 / grains.len().max(1) as f64,
        wall_grains,
        deepest_overlap_frac: worst.map_or(0.0, |w| w.2).max(wall_deepest),
        pour_top_m,
        criterion,
        out: PathBuf::new(),
    };
    Ok((grains, summary))
}

/// The largest of `|v|` and `|omega| r` over the grains, and the grain's index.
fn fastest(store: &GrainStore) -> (f64, usize) {
    let mut best = (0.0, 0);
    for k in 0..store.len() {
        let v = store.vel[k].length().max(store.omega[k].abs() * store.radius[k]);
        if v > best.0 {
            best = (v, k);
        }
    }
    best
}

/// Settles the scene's bed and writes it to `opts.out` (see [`settle_grains`]
/// and [`write_bed_csv`]). Refuses an existing file without `opts.force`
/// before it starts.
pub fn settle_scene(scene: &LoadedScenario, opts: &SettleOptions) -> Result<SettleSummary, String> {
    if !opts.force && opts.out.exists() {
        return Err(refusal(&opts.out));
    }
    let (grains, mut summary) = settle_grains(scene, opts.threads, opts.max_time_s, opts.criterion, opts.progress)?;
    write_bed_csv(&opts.out, &grains, opts.force)?;
    summary.out = opts.out.clone();
    Ok(summary)
}

fn refusal(path: &Path) -> String {
    format!("`{}` exists; pass --force to replace it", path.display())
}

/// Writes grains in the peer's CSV format (`id,x_m,y_m,u_m_s,v_m_s,omega_rad_s,diameter_m`,
/// every number in its shortest form that reads back to the same f64, so the
/// bed starts exactly where it came to rest). Atomic: written to a temporary
/// file next to `path`, then renamed (with `force`) or hard-linked (without:
/// the link fails if `path` appeared meanwhile), so no reader ever sees half a bed.
pub fn write_bed_csv(path: &Path, grains: &[GrainState], force: bool) -> Result<(), String> {
    if !force && path.exists() {
        return Err(refusal(path));
    }
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create `{}`: {e}", dir.display()))?;
    let name = path.file_name().ok_or_else(|| format!("`{}` is not a file name", path.display()))?;
    let tmp = dir.join(format!(".{}.tmp-{}", name.to_string_lossy(), std::process::id()));
    let err = |e: std::io::Error| format!("cannot write `{}`: {e}", tmp.display());
    {
        let file = std::fs::File::create(&tmp).map_err(err)?;
        let mut f = std::io::BufWriter::new(file);
        writeln!(f, "id,x_m,y_m,u_m_s,v_m_s,omega_rad_s,diameter_m").map_err(err)?;
        for g in grains {
            writeln!(
                f,
                "{},{:e},{:e},{:e},{:e},{:e},{:e}",
                g.id, g.pos.x, g.pos.y, g.vel.x, g.vel.y, g.omega, g.diameter_m
            )
            .map_err(err)?;
        }
        let file = f.into_inner().map_err(|e| err(e.into_error()))?;
        file.sync_all().map_err(err)?;
    }
    let done = if force {
        std::fs::rename(&tmp, path)
    } else {
        match std::fs::hard_link(&tmp, path) {
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                let _ = std::fs::remove_file(&tmp);
                return Err(refusal(path));
            }
            Ok(()) => std::fs::remove_file(&tmp),
            // A file system without hard links: a rename, after the check above.
            Err(_) => std::fs::rename(&tmp, path),
        }
    };
    done.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        format!("cannot move `{}` to `{}`: {e}", tmp.display(), path.display())
    })
}

/// `path` relative to the folder `base` (for the `bed_csv` line to put in a
/// scene, whose relative paths start at the scene's folder); `path` as given
/// when either cannot be resolved.
pub fn relative_to(path: &Path, base: &Path) -> PathBuf {
    let base = if base.as_os_str().is_empty() { Path::new(".") } else { base };
    let (Ok(p), Ok(b)) = (path.canonicalize(), base.canonicalize()) else {
        return path.to_path_buf();
    };
    let (pc, bc): (Vec<Component>, Vec<Component>) = (p.components().collect(), b.components().collect());
    let common = pc.iter().zip(&bc).take_while(|(a, b)| a == b).count();
    let mut out = PathBuf::new();
    for _ in common..bc.len() {
        out.push("..");
    }
    for c in &pc[common..] {
        out.push(c);
    }
    out
}
