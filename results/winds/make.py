"""Builds results/winds/ from the wind sweep's run folders (raw tables stay in
out/, not committed): one row per run in runs.csv and summary.md, the figures
as PNG. Run by results/winds/make.sh after the runs and their reports.

Every statistic is over the second half of the run (the column spins down
for seconds, and the steady-state detector, run.json `steady_state_s`,
fires early on a plateau of that drift or late on a fluctuation of a
few-grain flux; it is reported beside). A run whose transport died, or that never moved,
has its window's flux reported as measured (zero or nearly so), and its
transport state beside it. Where one setting (u*, seed, launched grains)
was run for several durations, runs.md lists each and the laws table and
the figures use the longest.

    make.py OUT_ROOT DEST
"""
import json
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pyarrow.dataset as ds

RHO = 1.2          # gas density [kg/m^3]
RHO_S = 2650.0     # grain density [kg/m^3]
D = 3.3e-4         # grain diameter [m]
G = 9.81           # gravity [m/s^2]
KAPPA = 0.40       # the column model's von Karman constant
M_P = RHO_S * math.pi / 6.0 * D**3   # grain mass [kg]


def table(run: Path, name: str) -> pd.DataFrame:
    return ds.dataset(run / name, format="parquet").to_table().to_pandas()


def scene_value(run: Path, key: str) -> float:
    for line in (run / "scenario.ron").read_text().splitlines():
        line = line.strip()
        if line.startswith(key + ":"):
            return float(line.split(":", 1)[1].strip().rstrip(",").replace("Some(", "").rstrip(")"))
    raise KeyError(key)


def decay_length(z: np.ndarray, q: np.ndarray) -> float:
    """e-folding height of q(z) [m]: a least-squares line through ln q
    against z, from 2 d above the bed (above the creeping layer) to where q
    falls below 1% of its value there."""
    keep = (z >= 2 * D) & (q > 0)
    z, q = z[keep], q[keep]
    if len(z) < 4:
        return float("nan")
    top = np.argmax(q < 0.01 * q[0]) if np.any(q < 0.01 * q[0]) else len(q)
    z, q = z[:top], q[:top]
    if len(z) < 4:
        return float("nan")
    slope = np.polyfit(z, np.log(q), 1)[0]
    return -1.0 / slope if slope < 0 else float("nan")


def one_run(run: Path, window: str = "half") -> dict:
    """One run's row. `window`: "half", the second half of the run (this
    study); "steady", from the run's steady state (or its half, if none) to
    its end (results/quick/)."""
    info = json.loads((run / "run.json").read_text())
    tau = scene_value(run, "top_shear_stress_pa")
    seed = int(scene_value(run, "seed"))
    launched = int(scene_value(run, "launched_count"))
    width = scene_value(run, "width_m")
    end = info["simulated_s"]
    start = end / 2
    if window == "steady":
        # (A statistics start of 0, a branch of a steady state, is a start.)
        steady = info.get("statistics_start_s")
        steady = info.get("steady_state_s") if steady is None else steady
        start = steady if steady is not None and steady < end else end / 2
    ts = table(run, "timeseries")
    ts = ts[ts.time_s >= start]
    half = start + (end - start) / 2
    first, second = ts[ts.time_s < half], ts[ts.time_s >= half]
    pr = table(run, "profiles")
    pr = pr[pr.time_s > start]   # windows ending inside the statistics window
    # Average the windows' profiles bin by bin, each window weighted by its samples.
    pr = pr.assign(cu=pr.concentration * pr.grain_u_m_s.fillna(0))
    # Bins are fixed in y; the bed surface moves a little between windows.
    g = pr.groupby("y_m")
    prof = pd.DataFrame({
        "z_above_bed_m": g.z_above_bed_m.mean(),
        "q": g.q_kg_m2_s.mean(),
        "c": g.concentration.mean(),
        "cu": g.cu.mean(),
        "gas_u": g.gas_u_m_s.mean(),
        "tau_fluid": g.tau_fluid_pa.mean(),
        "tau_grain": g.tau_grain_pa.mean(),
    }).reset_index(drop=True).sort_values("z_above_bed_m")
    prof["grain_u"] = prof.cu / prof.c.where(prof.c > 0)
    above = prof[prof.z_above_bed_m > 0]
    ev = table(run, "events")
    ev = ev[(ev.method == "crossing") & (ev.time_s >= start)]
    imp, lift = ev[ev.kind == "impact"], ev[ev.kind == "lift_off"]
    # Apparent roughness during saltation: the wind above the saltation layer
    # (0.4 to 0.8 of the column's height) is a log law with the top's u*;
    # z0s from its mean offset there.
    u_star = math.sqrt(tau / RHO)
    height = scene_value(run, "height_m")
    band = above[(above.z_above_bed_m > 0.4 * height) & (above.z_above_bed_m < 0.8 * height)]
    z0s = float(np.exp(np.mean(np.log(band.z_above_bed_m) - KAPPA * band.gas_u / u_star))) if len(band) else float("nan")
    def mean(x):
        return float(np.mean(x)) if len(x) else float("nan")
    # Hops: each grain's lift-off crossing followed by its next impact
    # crossing (of the plane impact_band_m above the bed); their time apart.
    hops = []
    for _, e in ev.sort_values("time_s").groupby("grain_id"):
        kinds, times = e.kind.to_numpy(), e.time_s.to_numpy()
        for k in range(len(e) - 1):
            if kinds[k] == "lift_off" and kinds[k + 1] == "impact":
                hops.append(times[k + 1] - times[k])
    # The report's fits of the four event distributions (flux-weighted crossings).
    fits = {}
    fp = run / "report" / "fits.parquet"
    if fp.is_file():
        f = pd.read_parquet(fp)
        for _, x in f[f.source == "events/crossing"].iterrows():
            if x.quantity in ("impact_speed", "lift_off_speed", "impact_angle", "lift_off_angle"):
                p2 = "" if pd.isna(x.p2) else f", {x.p2_name} {x.p2:.3g}"
                fits[f"{x.quantity}_fit"] = f"{x.model} ({x.p1_name} {x.p1:.3g}{p2}; R2 {x.r2:.2f})"
    return {
        "run": run.name,
        "u_star_m_s": u_star,
        "tau_pa": tau,
        "seed": seed,
        "launched": launched,
        "transport": info.get("transport"),
        "transport_died_s": info.get("transport_died_s"),
        "steady_state_s": info.get("steady_state_s"),
        "window_start_s": start,
        "window_end_s": end,
        "Q_kg_m_s": ts.flux_kg_m_s.mean(),
        "Q_first_half_kg_m_s": first.flux_kg_m_s.mean(),
        "Q_second_half_kg_m_s": second.flux_kg_m_s.mean(),
        "airborne_mean": ts.airborne.mean(),
        "M_kg_m2": ts.airborne.mean() * M_P / (width * D),
        "bed_surface_m": ts.bed_surface_m.mean(),
        "q_decay_m": decay_length(above.z_above_bed_m.to_numpy(), above.q.to_numpy()),
        "impact_n": len(imp),
        "impact_speed_m_s": mean(imp.speed_m_s),
        "impact_angle_deg": mean(imp.angle_deg),
        "lift_off_n": len(lift),
        "lift_off_speed_m_s": mean(lift.speed_m_s),
        "lift_off_angle_deg": mean(lift.angle_deg),
        # The stress still being drained from the air above (the column
        # spinning down), as a fraction of the top stress: 1 - (tau_fluid +
        # tau_grain) / tau_top at 1 cm and 10 cm; zero at steady state.
        "storage_1cm": float(1 - np.interp(0.01, above.z_above_bed_m, above.tau_fluid + above.tau_grain.fillna(0)) / tau),
        "storage_10cm": float(1 - np.interp(0.10, above.z_above_bed_m, above.tau_fluid + above.tau_grain.fillna(0)) / tau),
        "hop_time_s": mean(hops),
        "ballistic_hop_m": mean(2 * lift.speed_m_s**2 * np.sin(np.radians(lift.angle_deg)) * np.cos(np.radians(lift.angle_deg)) / G),
        "grain_u_1mm_m_s": float(np.interp(1e-3, above.z_above_bed_m, above.grain_u.fillna(0))),
        "z0s_m": z0s,
        "particle_steps_per_s": info.get("particle_steps_per_s"),
        **fits,
        "_profile": above,
        "_impact": imp,
        "_lift": lift,
    }


def main(root: Path, dest: Path) -> None:
    runs = sorted(p for p in root.iterdir() if (p / "run.json").is_file())
    rows = [one_run(r) for r in runs]
    # The longest run of each setting stands for it in the laws and figures.
    longest = {}
    for r in rows:
        key = (round(r["u_star_m_s"], 6), r["seed"], r["launched"])
        if key not in longest or r["window_end_s"] > longest[key]["window_end_s"]:
            longest[key] = r
    for r in rows:
        r["longest"] = longest[(round(r["u_star_m_s"], 6), r["seed"], r["launched"])] is r
    df = pd.DataFrame([{k: v for k, v in r.items() if not k.startswith("_")} for r in rows])
    df = df.sort_values(["launched", "u_star_m_s", "seed", "window_end_s"], ascending=[False, True, True, True])
    dest.mkdir(parents=True, exist_ok=True)
    df.to_csv(dest / "runs.csv", index=False, float_format="%.5g")
    cols = ["u_star_m_s", "seed", "launched", "transport", "steady_state_s", "window_start_s", "window_end_s",
            "Q_kg_m_s", "Q_first_half_kg_m_s", "Q_second_half_kg_m_s", "M_kg_m2", "q_decay_m",
            "impact_speed_m_s", "impact_angle_deg", "lift_off_speed_m_s", "lift_off_angle_deg",
            "grain_u_1mm_m_s", "z0s_m", "storage_1cm", "storage_10cm"]
    with open(dest / "runs.md", "w") as f:
        f.write("| " + " | ".join(cols) + " |\n|" + "---|" * len(cols) + "\n")
        for _, r in df.iterrows():
            f.write("| " + " | ".join(f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |\n")
    # The figures leave out u* = 3.5 m/s (its bed blown away; README).
    saltating = [r for r in rows if r["launched"] > 0 and r["u_star_m_s"] < 2 and r["longest"]]
    laws_table(df[(df.launched > 0) & df.longest], dest)
    figures(saltating, dest)


def laws(u: float) -> dict:
    """The transport laws at u* [m/s], each with its own constant and
    Bagnold's impact threshold for these grains (A = 0.08); zero below it."""
    ut = 0.08 * math.sqrt((RHO_S - RHO) / RHO * G * D)
    if u <= ut:
        return {"Bagnold": 1.5 * math.sqrt(D / 2.5e-4) * RHO / G * u**3, "Kawamura": 0.0, "Lettau": 0.0, "Duran": 0.0}
    return {
        "Bagnold": 1.5 * math.sqrt(D / 2.5e-4) * RHO / G * u**3,
        "Kawamura": 2.78 * RHO / G * (u - ut) * (u + ut) ** 2,
        "Lettau": 4.2 * math.sqrt(D / 2.5e-4) * RHO / G * u**2 * (u - ut),
        "Duran": 5.0 * RHO / G * ut * (u**2 - ut**2),
    }


def laws_table(df: pd.DataFrame, dest: Path) -> None:
    """saltecs's Q and M beside the laws' Q and the momentum-balance
    estimate of M (Pahtz & Duran 2018: M g = (tau - tau_t) / mu_b, mu_b = 0.63)."""
    ut = 0.08 * math.sqrt((RHO_S - RHO) / RHO * G * D)
    with open(dest / "laws.md", "w") as f:
        f.write("| u* [m/s] | seed | Q saltecs [kg/m/s] | Bagnold C=1.5 | Kawamura K=2.78 | Lettau C=4.2 | Duran C=5 "
                "| M saltecs [kg/m^2] | M = rho (u*^2 - u*t^2) / (0.63 g) |\n|---|---|---|---|---|---|---|---|---|\n")
        for _, r in df.iterrows():
            q = laws(r.u_star_m_s)
            m = max(0.0, RHO * (r.u_star_m_s**2 - ut**2) / (0.63 * G))
            f.write(f"| {r.u_star_m_s:.2f} | {r.seed} | {r.Q_kg_m_s:.3g} | {q['Bagnold']:.3g} | {q['Kawamura']:.3g} "
                    f"| {q['Lettau']:.3g} | {q['Duran']:.3g} | {r.M_kg_m2:.3g} | {m:.3g} |\n")


def u_ticks(a) -> None:
    a.set_xlim(0.17, 1.25)
    ticks = [0.2, 0.3, 0.4, 0.6, 0.8, 1.0]
    a.set_xticks(ticks, [f"{t:g}" for t in ticks])
    a.minorticks_off()


def figures(rows, dest: Path) -> None:
    rows = sorted(rows, key=lambda r: (r["u_star_m_s"], r["seed"]))
    cmap = plt.get_cmap("viridis")
    us = sorted({r["u_star_m_s"] for r in rows})
    colour = {u: cmap(i / max(1, len(us) - 1)) for i, u in enumerate(us)}
    first_seed = {}
    for r in rows:
        first_seed.setdefault(r["u_star_m_s"], r)
    # Q and M against u*, with the transport laws (results/winds/README.md).
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    u = np.array([r["u_star_m_s"] for r in rows])
    ax[0].plot(u, [r["Q_kg_m_s"] for r in rows], "ko", label="saltecs (each seed)")
    ax[1].plot(u, [r["M_kg_m2"] for r in rows], "ko")
    # The transport laws with their own constants and Bagnold's impact
    # threshold for these grains (A = 0.08: 0.214 m/s), not fitted to saltecs.
    ut = 0.08 * math.sqrt((RHO_S - RHO) / RHO * G * D)
    x = np.geomspace(ut * 1.001, 1.2, 200)
    law = {
        "Bagnold (1941), C = 1.5": 1.5 * math.sqrt(D / 2.5e-4) * RHO / G * x**3,
        "Kawamura (1951), K = 2.78": 2.78 * RHO / G * (x - ut) * (x + ut) ** 2,
        "Lettau & Lettau (1978), C = 4.2": 4.2 * math.sqrt(D / 2.5e-4) * RHO / G * x**2 * (x - ut),
        "Duran et al. (2011), C = 5": 5.0 * RHO / G * ut * (x**2 - ut**2),
    }
    for name, q in law.items():
        ax[0].plot(x, q, lw=1, label=name)
    ax[0].legend(fontsize=7)
    for a in ax:
        a.set_xscale("log"); a.set_yscale("log"); a.set_xlabel("u* [m/s]"); u_ticks(a)
    ax[0].set_ylabel("Q [kg/m/s]"); ax[1].set_ylabel("airborne mass M [kg/m^2]")
    fig.tight_layout(); fig.savefig(dest / "flux_and_mass.png", dpi=110); plt.close(fig)
    # Profiles: q(z), grain u(z), wind u(z) for the first seed of each u*.
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.6))
    for uu, r in first_seed.items():
        p = r["_profile"]
        lab = f"u* = {uu:.2f}"
        z = p.z_above_bed_m * 1e3
        ax[0].plot(p.q.where(p.q > 0), z, color=colour[uu], label=lab)
        ax[1].plot(p.grain_u, z, color=colour[uu], label=lab)
        ax[2].plot(p.gas_u, p.z_above_bed_m, color=colour[uu], label=lab)
    ax[0].set_xscale("log"); ax[0].set_xlabel("q [kg/m^2/s]"); ax[0].set_ylabel("z above bed [mm]"); ax[0].set_ylim(0, 100)
    ax[1].set_xlabel("mean grain u [m/s]"); ax[1].set_ylim(0, 100)
    ax[2].set_yscale("log"); ax[2].set_ylim(1e-4, 0.3); ax[2].set_xlabel("wind u [m/s]"); ax[2].set_ylabel("z above bed [m]")
    ax[0].legend(fontsize=7)
    fig.tight_layout(); fig.savefig(dest / "profiles.png", dpi=110); plt.close(fig)
    # How the grains' scales change with u*: decay length, speeds, roughness.
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.2))
    ax[0].plot(u, [r["q_decay_m"] * 1e3 for r in rows], "ko")
    ax[0].set_ylabel("q(z) decay length [mm]")
    ax[1].plot(u, [r["impact_speed_m_s"] for r in rows], "v", label="impact speed")
    ax[1].plot(u, [r["lift_off_speed_m_s"] for r in rows], "^", label="lift-off speed")
    ax[1].plot(u, [r["grain_u_1mm_m_s"] for r in rows], "s", label="mean grain u at 1 mm")
    ax[1].set_ylabel("[m/s]"); ax[1].legend(fontsize=7)
    ax[2].plot(u, [r["z0s_m"] for r in rows], "ko", label="saltecs: z0s from the wind at 0.4-0.8 H")
    ax[2].plot(x, 0.02 * x**2 / (2 * G), "r-", lw=1, label="Owen (1964): 0.02 u*^2 / 2g")
    ax[2].axhline(D / 30, color="grey", lw=1, ls="--", label="d/30 (bed at rest)")
    ax[2].set_yscale("log"); ax[2].set_ylabel("apparent roughness z0s [m]"); ax[2].legend(fontsize=7)
    for a in ax:
        a.set_xscale("log"); a.set_xlabel("u* [m/s]"); u_ticks(a)
    fig.tight_layout(); fig.savefig(dest / "scaling.png", dpi=110); plt.close(fig)
    # Impact and lift-off distributions.
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    for uu, r in first_seed.items():
        for k, (evs, name) in enumerate([(r["_impact"], "impact"), (r["_lift"], "lift-off")]):
            if len(evs) < 20:
                continue
            ax[k][0].hist(evs.speed_m_s, bins=40, range=(0, 4 if uu < 2 else 10), density=True, histtype="step", color=colour[uu], label=f"u* = {uu:.2f}")
            ax[k][1].hist(evs.angle_deg, bins=45, range=(0, 90 if k == 0 else 180), density=True, histtype="step", color=colour[uu])
            ax[k][0].set_xlabel(f"{name} speed [m/s]"); ax[k][1].set_xlabel(f"{name} angle from the horizontal [deg]")
    ax[0][0].legend(fontsize=7)
    fig.tight_layout(); fig.savefig(dest / "impact_lift_off.png", dpi=110); plt.close(fig)


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
