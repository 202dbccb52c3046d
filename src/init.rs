//! The initial state: a generated bed (as in the paper) or a CSV file, plus the
//! grains launched above it.

use std::path::Path;

use saltecs_components::scenario::Scenario;
use saltecs_components::{DVec2, GrainState};

/// A small, fully specified generator (SplitMix64), so that a seed gives the
/// same initial state on every platform and every saltecs version.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed ^ 0x05A1_7EC5_0000_0001)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }
}

/// Builds the initial grains of a scene: the bed, then the launched grains
/// (ids continue after the bed's).
pub fn initial_state(s: &Scenario, base_dir: &Path) -> Result<Vec<GrainState>, String> {
    let mut rng = Rng::new(s.grains.seed);
    let mut grains = match &s.grains.bed_csv {
        Some(file) => {
            let path = base_dir.join(file);
            let bed = read_csv(&path)?;
            if bed.len() != s.grains.bed_count as usize {
                return Err(format!(
                    "scenario field `grains.bed_count` = {} but `grains.bed_csv` ({}) has {} grains",
                    s.grains.bed_count,
                    path.display(),
                    bed.len()
                ));
            }
            // A bed written for another box would be wrapped into this one
            // silently, grains piled on grains: refused, naming the first.
            let (w, h) = (s.domain.width_m, s.domain.height_m);
            if let Some((row, g)) = bed.iter().enumerate().find(|(_, g)| {
                let r = 0.5 * g.diameter_m;
                !(g.pos.x >= 0.0 && g.pos.x <= w && g.pos.y + r <= h)
            }) {
                return Err(format!(
                    "the bed CSV `{}` (grains.bed_csv), data row {}: grain {} at ({}, {}) m of diameter {} m \
                     lies outside the domain, x in [0, {w}] m (domain.width_m) and y + d/2 <= {h} m \
                     (domain.height_m); was the bed written for another box?",
                    path.display(),
                    row + 1,
                    g.id,
                    g.pos.x,
                    g.pos.y,
                    g.diameter_m
                ));
            }
            bed
        }
        None => generate_bed(s, &mut rng),
    };
    let w = s.domain.width_m;
    for g in &grains {
        if !(g.pos.x.is_finite() && g.pos.y.is_finite()) || g.pos.y > s.domain.height_m || g.pos.y < 0.0 {
            return Err(format!("grain {} at ({}, {}) m lies outside the domain", g.id, g.pos.x, g.pos.y));
        }
    }
    for g in &mut grains {
        g.pos.x = g.pos.x.rem_euclid(w);
    }
    let top = grains.iter().map(|g| g.pos.y + 0.5 * g.diameter_m).fold(0.0, f64::max);
    launch(s, top, &mut grains, &mut rng);
    check_overlaps(s, &grains)?;
    Ok(grains)
}

/// The deepest overlap allowed in an initial state, as a fraction of the
/// smaller diameter of the pair (or of the grain's, against the wall). A
/// settled bed overlaps by about 1e-4 d (the peer's beds: 1.2e-4 d; the static
/// overlap under n grains is n m g / k); an overlap `delta` is a compressed
/// spring that throws the pair apart at `delta sqrt(k / m_eff)` in its first
/// steps: 0.8 m/s at 1% of the paper's grains, 24 m/s at 30% (a bed that explodes).
pub const MAX_INITIAL_OVERLAP_FRAC: f64 = 0.01;

/// Refuses an initial state in which two grains, or a grain and the bottom
/// wall, overlap by more than [`MAX_INITIAL_OVERLAP_FRAC`]: the message gives
/// how many do, the deepest one and what to change.
pub fn check_overlaps(s: &Scenario, grains: &[GrainState]) -> Result<(), String> {
    let limit = MAX_INITIAL_OVERLAP_FRAC;
    let (pairs, worst) = deep_overlaps(grains, s.domain.width_m, limit);
    let wall: Vec<&GrainState> =
        grains.iter().filter(|g| 0.5 * g.diameter_m - g.pos.y > limit * g.diameter_m).collect();
    let source = match &s.grains.bed_csv {
        Some(f) => format!("the bed CSV `{f}` (grains.bed_csv)"),
        None => "the initial state".to_string(),
    };
    let k = s.contact.stiffness_n_m;
    let mass = |d: f64| saltecs_components::GrainProps::sphere_mass_kg(s.grains.density_kg_m3, d);
    if let Some((a, b, frac)) = worst {
        let (ga, gb) = (&grains[a], &grains[b]);
        let d = ga.diameter_m.min(gb.diameter_m);
        let (ma, mb) = (mass(ga.diameter_m), mass(gb.diameter_m));
        let speed = frac * d * (k * (ma + mb) / (ma * mb)).sqrt();
        return Err(format!(
            "{source} has {pairs} pair{} of grains overlapping by more than {limit} of a diameter (the most a \
             settled bed has is about 1e-4); the deepest, grains {} at ({:.6e}, {:.6e}) m and {} at ({:.6e}, \
             {:.6e}) m, overlap by {frac:.3} d = {:.3e} m, a compressed spring (k = {k} N/m) that would throw \
             them apart at about {speed:.2} m/s. Move the grains apart so that no two overlap by more than \
             {limit} d (for example start from a settled bed written by a previous run, or space the lattice \
             by at least one diameter)",
            if pairs == 1 { "" } else { "s" },
            ga.id,
            ga.pos.x,
            ga.pos.y,
            gb.id,
            gb.pos.x,
            gb.pos.y,
            frac * d
        ));
    }
    if let Some(g) =
        wall.iter().max_by(|a, b| (a.diameter_m - 2.0 * a.pos.y).total_cmp(&(b.diameter_m - 2.0 * b.pos.y)))
    {
        let frac = (0.5 * g.diameter_m - g.pos.y) / g.diameter_m;
        return Err(format!(
            "{source} has {} grain{} overlapping the bottom wall by more than {limit} of a diameter; the deepest, \
             grain {} at y = {:.6e} m, by {frac:.3} d. Raise them to y >= d/2 = {:.6e} m",
            wall.len(),
            if wall.len() == 1 { "" } else { "s" },
            g.id,
            g.pos.y,
            0.5 * g.diameter_m
        ));
    }
    Ok(())
}

/// Pairs of grains (periodic in x over `width_m`) overlapping by more than
/// `limit` of the smaller diameter: their count and the deepest, as indices
/// into `grains` and its overlap fraction. Sorts the grains into cells of the
/// largest diameter and looks only at neighbouring cells: N log N, not N^2.
pub fn deep_overlaps(grains: &[GrainState], width_m: f64, limit: f64) -> (usize, Option<(usize, usize, f64)>) {
    let d_max = grains.iter().map(|g| g.diameter_m).fold(0.0, f64::max);
    if grains.len() < 2 || d_max <= 0.0 {
        return (0, None);
    }
    let nx = ((width_m / d_max).floor() as i64).max(1);
    let cell_w = width_m / nx as f64;
    let key = |g: &GrainState| {
        let cx = ((g.pos.x / cell_w).floor() as i64).clamp(0, nx - 1);
        ((g.pos.y / d_max).floor() as i64, cx)
    };
    let mut order: Vec<usize> = (0..grains.len()).collect();
    order.sort_by_key(|&i| key(&grains[i]));
    let keys: Vec<(i64, i64)> = order.iter().map(|&i| key(&grains[i])).collect();
    let (mut count, mut worst): (usize, Option<(usize, usize, f64)>) = (0, None);
    for (pos_a, &a) in order.iter().enumerate() {
        let (cy, cx) = keys[pos_a];
        let mut cols: Vec<i64> = (-1..=1).map(|o| (cx + o).rem_euclid(nx)).collect();
        cols.sort_unstable();
        cols.dedup();
        for dy in -1..=1 {
            for &c in &cols {
                let k = (cy + dy, c);
                let lo = keys.partition_point(|&q| q < k);
                let hi = keys.partition_point(|&q| q <= k);
                for &b in &order[lo..hi] {
                    if b <= a {
                        continue;
                    }
                    let (ga, gb) = (&grains[a], &grains[b]);
                    let mut dx = gb.pos.x - ga.pos.x;
                    dx -= width_m * (dx / width_m).round();
                    let dist = (dx * dx + (gb.pos.y - ga.pos.y).powi(2)).sqrt();
                    let frac = (0.5 * (ga.diameter_m + gb.diameter_m) - dist) / ga.diameter_m.min(gb.diameter_m);
                    if frac > limit {
                        count += 1;
                        if worst.is_none_or(|w| frac > w.2) {
                            worst = Some((a, b, frac));
                        }
                    }
                }
            }
        }
    }
    (count, worst)
}

/// A bed as in the paper: rows of grains on a slightly loose hexagonal lattice
/// (spacing 1.02 d, 1% jitter) resting on the wall; 8000 grains of 0.33 mm
/// across 0.15 m make about 18 rows, 5.4 mm. It settles in the first
/// milliseconds of the run.
pub fn generate_bed(s: &Scenario, rng: &mut Rng) -> Vec<GrainState> {
    let d = s.grains.diameter_m;
    let w = s.domain.width_m;
    let spacing = 1.02 * d;
    let per_row = ((w / spacing).floor() as usize).max(1);
    let dx = w / per_row as f64;
    let dy = spacing * 3f64.sqrt() / 2.0;
    let n = s.grains.bed_count as usize;
    let mut out = Vec::with_capacity(n + s.grains.launched_count as usize);
    for k in 0..n {
        let (row, col) = (k / per_row, k % per_row);
        let shift = if row % 2 == 1 { 0.5 * dx } else { 0.0 };
        let jx = rng.range(-0.01, 0.01) * d;
        let jy = rng.range(0.0, 0.01) * d;
        out.push(GrainState {
            id: k as u32,
            pos: DVec2::new((col as f64 * dx + shift + 0.5 * dx + jx).rem_euclid(w), 0.5 * d + row as f64 * dy + jy),
            vel: DVec2::ZERO,
            omega: 0.0,
            diameter_m: d,
            fixed: false,
        });
    }
    out
}

/// Places the launched grains at random, without overlaps, between 5
/// diameters and `launch_height_m` above the bed top.
fn launch(s: &Scenario, bed_top: f64, grains: &mut Vec<GrainState>, rng: &mut Rng) {
    let d = s.grains.diameter_m;
    let lo = bed_top + 5.0 * d;
    let hi = (bed_top + s.grains.launch_height_m).min(s.domain.height_m - d).max(lo);
    let first = grains.iter().map(|g| g.id + 1).max().unwrap_or(0);
    let start = grains.len();
    for k in 0..s.grains.launched_count {
        let mut p = DVec2::ZERO;
        for _attempt in 0..1000 {
            p = DVec2::new(rng.range(0.0, s.domain.width_m), rng.range(lo, hi));
            if grains[start..].iter().all(|g| g.pos.distance(p) > 1.5 * d) {
                break;
            }
        }
        grains.push(GrainState {
            id: first + k,
            pos: p,
            vel: DVec2::new(s.grains.launch_velocity_m_s.0, s.grains.launch_velocity_m_s.1),
            omega: 0.0,
            diameter_m: d,
            fixed: false,
        });
    }
}

/// Reads a bed in the peer's CSV format: `id,x_m,y_m,u_m_s,v_m_s,omega_rad_s,diameter_m`.
pub fn read_csv(path: &Path) -> Result<Vec<GrainState>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read bed CSV `{}`: {e}", path.display()))?;
    let mut lines = text.lines().enumerate();
    let expected = "id,x_m,y_m,u_m_s,v_m_s,omega_rad_s,diameter_m";
    match lines.next() {
        Some((_, h)) if h.trim() == expected => {}
        other => {
            return Err(format!(
                "{}:1: header must be `{expected}`, found `{}`",
                path.display(),
                other.map(|(_, h)| h).unwrap_or("")
            ));
        }
    }
    let mut out = Vec::new();
    for (no, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        let bad = |what: &str| format!("{}:{}: {what}: `{line}`", path.display(), no + 1);
        if f.len() != 7 {
            return Err(bad("expected 7 columns"));
        }
        let num = |k: usize| f[k].trim().parse::<f64>().map_err(|_| bad("not a number"));
        let id: u32 = f[0].trim().parse().map_err(|_| bad("id is not a non-negative integer"))?;
        let d = num(6)?;
        if d.is_nan() || d <= 0.0 {
            return Err(bad("diameter_m must be > 0"));
        }
        for k in 1..6 {
            if !num(k)?.is_finite() {
                return Err(bad("not a finite number"));
            }
        }
        out.push(GrainState {
            id,
            pos: DVec2::new(num(1)?, num(2)?),
            vel: DVec2::new(num(3)?, num(4)?),
            omega: num(5)?,
            diameter_m: d,
            fixed: false,
        });
    }
    let mut ids: Vec<u32> = out.iter().map(|g| g.id).collect();
    ids.sort_unstable();
    if ids.windows(2).any(|w| w[0] == w[1]) {
        return Err(format!("{}: grain ids are not unique", path.display()));
    }
    Ok(out)
}
