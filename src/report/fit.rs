//! Pure fitting and goodness-of-fit functions for the report: slices in,
//! structs out, no I/O, so each can be checked against samples drawn from a
//! known distribution.
//!
//! Fits are maximum likelihood (the paper regresses on histograms instead);
//! R^2 is computed as the paper does, from the histogram density against the
//! fitted density, and the Kolmogorov-Smirnov test is given beside it.

use statrs::distribution::{Continuous, ContinuousCDF, Exp, LogNormal, Normal};
use statrs::function::erf::erf;

/// sqrt(pi/2): the half-normal scale of Eq. (43), whose mean is 1.
pub const EQ43_SIGMA: f64 = 1.253_314_137_315_500_3;

/// A fitted (or prescribed) density. Parameters carry the units of the sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Model {
    /// Eq. (20): ln x ~ N(ln B, A^2); `a` = A (dimensionless), `b` = B (units of x).
    LogNormal { a: f64, b: f64 },
    /// Eq. (21) / (25): P(x) = exp(-x/A) / A for x >= 0; `a` = A = the mean.
    Exponential { a: f64 },
    /// Normal with mean and standard deviation.
    Normal { mean: f64, sd: f64 },
    /// Half-normal on x >= 0 with scale sigma (mean sigma sqrt(2/pi)).
    /// Eq. (43) is sigma = sqrt(pi/2).
    HalfNormal { sigma: f64 },
}

impl Model {
    /// Eq. (43), f(v*) = (2/pi) exp(-v*^2/pi): no free parameter.
    pub fn eq43() -> Model {
        Model::HalfNormal { sigma: EQ43_SIGMA }
    }

    /// Probability density at x [1/units of x].
    pub fn pdf(&self, x: f64) -> f64 {
        match *self {
            Model::LogNormal { a, b } => {
                if x <= 0.0 {
                    0.0
                } else {
                    LogNormal::new(b.ln(), a).map(|d| d.pdf(x)).unwrap_or(f64::NAN)
                }
            }
            Model::Exponential { a } => {
                if x < 0.0 {
                    0.0
                } else {
                    Exp::new(1.0 / a).map(|d| d.pdf(x)).unwrap_or(f64::NAN)
                }
            }
            Model::Normal { mean, sd } => Normal::new(mean, sd).map(|d| d.pdf(x)).unwrap_or(f64::NAN),
            Model::HalfNormal { sigma } => {
                if x < 0.0 {
                    0.0
                } else {
                    (2.0 / std::f64::consts::PI).sqrt() / sigma * (-x * x / (2.0 * sigma * sigma)).exp()
                }
            }
        }
    }

    /// Cumulative distribution at x.
    pub fn cdf(&self, x: f64) -> f64 {
        match *self {
            Model::LogNormal { a, b } => {
                if x <= 0.0 {
                    0.0
                } else {
                    LogNormal::new(b.ln(), a).map(|d| d.cdf(x)).unwrap_or(f64::NAN)
                }
            }
            Model::Exponential { a } => Exp::new(1.0 / a).map(|d| d.cdf(x.max(0.0))).unwrap_or(f64::NAN),
            Model::Normal { mean, sd } => Normal::new(mean, sd).map(|d| d.cdf(x)).unwrap_or(f64::NAN),
            Model::HalfNormal { sigma } => {
                if x <= 0.0 {
                    0.0
                } else {
                    erf(x / (sigma * std::f64::consts::SQRT_2))
                }
            }
        }
    }
}

/// Log-normal MLE, Eq. (20).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LogNormalFit {
    /// Samples used (finite and > 0).
    pub n: usize,
    /// A: population standard deviation of ln x (dimensionless).
    pub a: f64,
    pub a_se: f64,
    /// ln B: mean of ln x.
    pub ln_b: f64,
    pub ln_b_se: f64,
    /// B = exp(mean ln x), the median (units of x); se by the delta method.
    pub b: f64,
    pub b_se: f64,
}

impl LogNormalFit {
    pub fn model(&self) -> Model {
        Model::LogNormal { a: self.a, b: self.b }
    }
}

/// Fits Eq. (20) by maximum likelihood: ln B = mean(ln x), A = population sd of
/// ln x, se(ln B) = A/sqrt(n), se(A) = A/sqrt(2n). Non-positive and non-finite
/// values are skipped; None when fewer than 2 remain or they are all equal.
pub fn fit_lognormal(x: &[f64]) -> Option<LogNormalFit> {
    let logs: Vec<f64> = x.iter().filter(|v| v.is_finite() && **v > 0.0).map(|v| v.ln()).collect();
    let (n, mean, var) = mean_var(&logs)?;
    let a = var.sqrt();
    if a <= 0.0 {
        return None;
    }
    let nf = n as f64;
    let ln_b_se = a / nf.sqrt();
    let b = mean.exp();
    Some(LogNormalFit { n, a, a_se: a / (2.0 * nf).sqrt(), ln_b: mean, ln_b_se, b, b_se: b * ln_b_se })
}

/// Exponential MLE, Eq. (21).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExponentialFit {
    /// Samples used (finite and >= 0).
    pub n: usize,
    /// A = the sample mean (units of x).
    pub a: f64,
    /// A / sqrt(n).
    pub a_se: f64,
}

impl ExponentialFit {
    pub fn model(&self) -> Model {
        Model::Exponential { a: self.a }
    }
}

/// Fits Eq. (21) by maximum likelihood (A = mean). Negative and non-finite
/// values are skipped; None when fewer than 2 remain or the mean is 0.
pub fn fit_exponential(x: &[f64]) -> Option<ExponentialFit> {
    let v: Vec<f64> = x.iter().copied().filter(|v| v.is_finite() && *v >= 0.0).collect();
    let (n, mean, _) = mean_var(&v)?;
    if mean <= 0.0 {
        return None;
    }
    Some(ExponentialFit { n, a: mean, a_se: mean / (n as f64).sqrt() })
}

/// Normal MLE.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormalFit {
    pub n: usize,
    pub mean: f64,
    /// sd / sqrt(n).
    pub mean_se: f64,
    /// Population (MLE) standard deviation.
    pub sd: f64,
    /// sd / sqrt(2n).
    pub sd_se: f64,
}

impl NormalFit {
    pub fn model(&self) -> Model {
        Model::Normal { mean: self.mean, sd: self.sd }
    }
}

/// Fits a normal by maximum likelihood (mean, population sd). Non-finite values
/// are skipped; None when fewer than 2 remain or they are all equal.
pub fn fit_normal(x: &[f64]) -> Option<NormalFit> {
    let v: Vec<f64> = x.iter().copied().filter(|v| v.is_finite()).collect();
    let (n, mean, var) = mean_var(&v)?;
    let sd = var.sqrt();
    if sd <= 0.0 {
        return None;
    }
    let nf = n as f64;
    Some(NormalFit { n, mean, mean_se: sd / nf.sqrt(), sd, sd_se: sd / (2.0 * nf).sqrt() })
}

/// Half-normal MLE.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HalfNormalFit {
    pub n: usize,
    /// sigma = sqrt(mean(x^2)) (units of x).
    pub sigma: f64,
    /// sigma / sqrt(2n).
    pub sigma_se: f64,
}

impl HalfNormalFit {
    pub fn model(&self) -> Model {
        Model::HalfNormal { sigma: self.sigma }
    }
}

/// Fits a half-normal scale by maximum likelihood: sigma^2 = mean(x^2).
/// Negative and non-finite values are skipped; None when fewer than 2 remain
/// or all are 0.
pub fn fit_halfnormal(x: &[f64]) -> Option<HalfNormalFit> {
    let v: Vec<f64> = x.iter().copied().filter(|v| v.is_finite() && *v >= 0.0).collect();
    if v.len() < 2 {
        return None;
    }
    let n = v.len();
    let sigma = (v.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt();
    if sigma <= 0.0 {
        return None;
    }
    Some(HalfNormalFit { n, sigma, sigma_se: sigma / (2.0 * n as f64).sqrt() })
}

/// The ascending grains' v* = v / mean(v) over v > 0 (the paper's definition
/// below Eq. 43). Returns (v*, mean(v) [units of v]); empty and NaN when no
/// grain ascends.
pub fn nondimensional_ascending(v: &[f64]) -> (Vec<f64>, f64) {
    let up: Vec<f64> = v.iter().copied().filter(|v| v.is_finite() && *v > 0.0).collect();
    if up.is_empty() {
        return (Vec::new(), f64::NAN);
    }
    let mean = up.iter().sum::<f64>() / up.len() as f64;
    (up.iter().map(|v| v / mean).collect(), mean)
}

/// Sample moments.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Moments {
    pub n: usize,
    pub mean: f64,
    /// Sample standard deviation (divisor n - 1).
    pub sd: f64,
    /// Adjusted Fisher-Pearson skewness G1 = sqrt(n(n-1))/(n-2) * m3 / m2^1.5
    /// (m_k the central moments with divisor n); NaN for n < 3.
    pub skewness: f64,
}

/// Mean, sample sd and G1 skewness of the finite values; None when fewer than 2.
pub fn moments(x: &[f64]) -> Option<Moments> {
    let v: Vec<f64> = x.iter().copied().filter(|v| v.is_finite()).collect();
    let (n, mean, m2) = mean_var(&v)?;
    let nf = n as f64;
    let m3 = v.iter().map(|x| (x - mean).powi(3)).sum::<f64>() / nf;
    let skewness =
        if n >= 3 && m2 > 0.0 { (nf * (nf - 1.0)).sqrt() / (nf - 2.0) * m3 / m2.powf(1.5) } else { f64::NAN };
    Some(Moments { n, mean, sd: (m2 * nf / (nf - 1.0)).sqrt(), skewness })
}

/// Count, mean and population variance of the values; None when fewer than 2.
fn mean_var(v: &[f64]) -> Option<(usize, f64, f64)> {
    if v.len() < 2 {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    Some((v.len(), mean, var))
}

/// One-sample Kolmogorov-Smirnov result.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ks {
    /// sup |F_n - F|.
    pub d: f64,
    /// Asymptotic p-value P(K > D sqrt(n)) of the Kolmogorov distribution.
    /// Optimistic (too large) when the model's parameters were fitted to the
    /// same sample.
    pub p: f64,
}

/// KS statistic D of the finite values against a CDF, with its asymptotic
/// p-value; None for an empty sample.
pub fn ks_test(x: &[f64], cdf: impl Fn(f64) -> f64) -> Option<Ks> {
    let mut v: Vec<f64> = x.iter().copied().filter(|v| v.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len() as f64;
    let mut d = 0.0f64;
    for (i, &x) in v.iter().enumerate() {
        let f = cdf(x);
        d = d.max((i as f64 + 1.0) / n - f).max(f - i as f64 / n);
    }
    Some(Ks { d, p: kolmogorov_sf(d * n.sqrt()) })
}

/// Survival function of the Kolmogorov distribution, P(K > lambda).
///
/// Written here rather than taken from statrs because statrs keeps it private
/// and sums only the alternating series, which converges poorly for small
/// lambda; the theta-function form is used there instead.
pub fn kolmogorov_sf(lambda: f64) -> f64 {
    if !lambda.is_finite() || lambda <= 0.0 {
        return 1.0;
    }
    let p = if lambda < 1.18 {
        // K(l) = sqrt(2 pi)/l * sum_k exp(-(2k-1)^2 pi^2 / (8 l^2))
        let c = std::f64::consts::PI.powi(2) / (8.0 * lambda * lambda);
        let s: f64 = (1..=6).map(|k| (-(2.0 * k as f64 - 1.0).powi(2) * c).exp()).sum();
        1.0 - (2.0 * std::f64::consts::PI).sqrt() / lambda * s
    } else {
        // 2 sum_k (-1)^(k-1) exp(-2 k^2 l^2)
        2.0 * (1..=20)
            .map(|k| {
                let k = k as f64;
                let sign = if k as u64 % 2 == 1 { 1.0 } else { -1.0 };
                sign * (-2.0 * k * k * lambda * lambda).exp()
            })
            .sum::<f64>()
    };
    p.clamp(0.0, 1.0)
}

/// A density histogram.
#[derive(Clone, Debug, PartialEq)]
pub struct Histogram {
    /// Bin edges, len = bins + 1 (units of x).
    pub edges: Vec<f64>,
    pub counts: Vec<u64>,
    /// counts / (total * width) [1/units of x], so the bars integrate to the
    /// fraction of the sample inside the edges.
    pub density: Vec<f64>,
    /// Finite samples, including any outside the edges.
    pub total: usize,
}

impl Histogram {
    pub fn bins(&self) -> usize {
        self.counts.len()
    }

    pub fn centre(&self, i: usize) -> f64 {
        0.5 * (self.edges[i] + self.edges[i + 1])
    }
}

/// Freedman-Diaconis bin count over [min, max]: width 2 IQR n^(-1/3),
/// clamped to 5..=200 bins (sqrt(n) bins when the IQR is 0).
pub fn freedman_diaconis_bins(x: &[f64]) -> usize {
    let mut v: Vec<f64> = x.iter().copied().filter(|v| v.is_finite()).collect();
    if v.len() < 2 {
        return 5;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let range = v[n - 1] - v[0];
    let iqr = quantile_sorted(&v, 0.75) - quantile_sorted(&v, 0.25);
    let bins = if iqr > 0.0 && range > 0.0 {
        (range / (2.0 * iqr * (n as f64).powf(-1.0 / 3.0))).ceil()
    } else {
        (n as f64).sqrt().ceil()
    };
    (bins as usize).clamp(5, 200)
}

/// Linear-interpolated quantile of sorted values.
fn quantile_sorted(v: &[f64], q: f64) -> f64 {
    let pos = q * (v.len() - 1) as f64;
    let i = pos.floor() as usize;
    let j = (i + 1).min(v.len() - 1);
    v[i] + (pos - i as f64) * (v[j] - v[i])
}

/// Histogram of the finite values on the given edges (values outside are
/// counted in `total` only; the last bin includes its right edge).
pub fn histogram_on(x: &[f64], edges: &[f64]) -> Histogram {
    let bins = edges.len().saturating_sub(1);
    let mut counts = vec![0u64; bins];
    let mut total = 0usize;
    for &v in x.iter().filter(|v| v.is_finite()) {
        total += 1;
        if bins == 0 || v < edges[0] || v > edges[bins] {
            continue;
        }
        // Edges are uniform in practice, but a search keeps this right for any.
        let i = edges.partition_point(|e| *e <= v).saturating_sub(1).min(bins - 1);
        counts[i] += 1;
    }
    let density = (0..bins)
        .map(|i| if total == 0 { 0.0 } else { counts[i] as f64 / (total as f64 * (edges[i + 1] - edges[i])) })
        .collect();
    Histogram { edges: edges.to_vec(), counts, density, total }
}

/// Histogram over [min, max] with the Freedman-Diaconis bin count; None for
/// fewer than 2 finite values.
pub fn histogram_fd(x: &[f64]) -> Option<Histogram> {
    let v: Vec<f64> = x.iter().copied().filter(|v| v.is_finite()).collect();
    if v.len() < 2 {
        return None;
    }
    let (mut lo, mut hi) = v.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &x| (l.min(x), h.max(x)));
    if hi <= lo {
        lo -= 0.5;
        hi += 0.5;
    }
    let bins = freedman_diaconis_bins(&v);
    let edges: Vec<f64> = (0..=bins).map(|i| lo + (hi - lo) * i as f64 / bins as f64).collect();
    Some(histogram_on(&v, &edges))
}

/// R^2 = 1 - SS_res/SS_tot of the histogram density against the model's
/// density averaged over each bin, (F(b) - F(a)) / (b - a). Averaging over the
/// bin rather than taking the pdf at its centre keeps steep densities (the
/// exponential near 0) from being penalised for the binning alone.
pub fn r2_histogram(h: &Histogram, cdf: impl Fn(f64) -> f64) -> f64 {
    let bins = h.bins();
    if bins == 0 {
        return f64::NAN;
    }
    let mean = h.density.iter().sum::<f64>() / bins as f64;
    let mut ss_res = 0.0;
    let mut ss_tot = 0.0;
    for i in 0..bins {
        let (a, b) = (h.edges[i], h.edges[i + 1]);
        let expected = (cdf(b) - cdf(a)) / (b - a);
        ss_res += (h.density[i] - expected).powi(2);
        ss_tot += (h.density[i] - mean).powi(2);
    }
    if ss_tot > 0.0 { 1.0 - ss_res / ss_tot } else { f64::NAN }
}

/// Least-squares fit of Eq. (25), q_v(z) = q_v0 exp(-a z / d_p), on ln q_v.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DecayFit {
    /// Points used (z > z_min, q > 0).
    pub n: usize,
    /// a (dimensionless).
    pub a: f64,
    /// From the slope's standard error; NaN for n = 2.
    pub a_se: f64,
    /// q_v0: the fit extrapolated to z = 0 (units of q).
    pub q0: f64,
    pub q0_se: f64,
    /// d_p / a [m]: the height over which q_v falls by e.
    pub decay_length_m: f64,
    pub decay_length_se_m: f64,
    /// R^2 of ln q_v.
    pub r2: f64,
}

/// Fits Eq. (25) to points (z [m] above the bed, q) with z > z_min and q > 0 by
/// least squares on ln q; `d_p` the grain diameter [m]. None for fewer than 2
/// points or no spread in z.
pub fn fit_exp_decay(z: &[f64], q: &[f64], d_p: f64, z_min: f64) -> Option<DecayFit> {
    let pts: Vec<(f64, f64)> = z
        .iter()
        .zip(q)
        .filter(|(z, q)| z.is_finite() && q.is_finite() && **z > z_min && **q > 0.0)
        .map(|(z, q)| (*z, q.ln()))
        .collect();
    let n = pts.len();
    if n < 2 {
        return None;
    }
    let nf = n as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / nf;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / nf;
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let syy: f64 = pts.iter().map(|p| (p.1 - my).powi(2)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let slope = sxy / sxx;
    let intercept = my - slope * mx;
    let ss_res: f64 = pts.iter().map(|p| (p.1 - intercept - slope * p.0).powi(2)).sum();
    let (slope_se, intercept_se) = if n > 2 {
        let s2 = ss_res / (nf - 2.0);
        ((s2 / sxx).sqrt(), (s2 * (1.0 / nf + mx * mx / sxx)).sqrt())
    } else {
        (f64::NAN, f64::NAN)
    };
    let a = -slope * d_p;
    let a_se = slope_se * d_p;
    let q0 = intercept.exp();
    let r2 = if syy > 0.0 { 1.0 - ss_res / syy } else { f64::NAN };
    Some(DecayFit {
        n,
        a,
        a_se,
        q0,
        q0_se: q0 * intercept_se,
        decay_length_m: d_p / a,
        decay_length_se_m: d_p / (a * a) * a_se,
        r2,
    })
}
