"""Reference drag values for `systems/src/gas/fluid.rs` (test `drag_matches_di_felice_1994`).

Written from the paper's Eqs. (7)-(9) (Kang & Liu 2009, after Di Felice 1994),
not from the Rust code: the force on a grain in a slip w = u_f - u_p is

    F = 0.5 C_d0 rho (pi d^2 / 4) alpha^2 |w| w alpha^(-chi)
    C_d0 = (0.63 + 4.8 / sqrt(Re))^2,  Re = alpha rho d |w| / mu
    chi = 3.7 - 0.65 exp(-(1.5 - log10 Re)^2 / 2)      (physics-notes item 4)

and the test's `beta` is F / w. Evaluated in 50-digit decimal arithmetic
(standard library only), so the table's own rounding is far below the test's
1e-6 tolerance. Run `python3 tests/python/di_felice_reference.py` and paste
its output into the test to regenerate the table.
"""

from decimal import Decimal, getcontext

getcontext().prec = 50
PI = Decimal("3.14159265358979323846264338327950288419716939937510")

# The paper's air and grain (SI): d [m], rho [kg/m^3], mu [Pa s].
D, RHO, MU = 3.3e-4, 1.2, 1.785e-5
# Particle Reynolds numbers across Di Felice's range (10^1.5 is where chi is
# smallest, 3.05) and void fractions from a packed bed (0.4) to free air.
RES = ["0.1", "1", "10", "31.62277660168379", "100", "1000"]
ALPHAS = [0.4, 0.55, 0.7, 0.85, 1.0]


def dec(x):
    """The exact value of a float (the Rust test passes the same double)."""
    return Decimal(x)


def force(d, rho, mu, alpha, w):
    """Eq. (7) for a slip w > 0 [N]."""
    re = alpha * rho * d * w / mu
    cd0 = (Decimal("0.63") + Decimal("4.8") / re.sqrt()) ** 2
    chi = Decimal("3.7") - Decimal("0.65") * (-((Decimal("1.5") - re.log10()) ** 2) / 2).exp()
    voidage = (2 * alpha.ln()).exp() * (-chi * alpha.ln()).exp()  # alpha^2 alpha^-chi
    return Decimal("0.5") * cd0 * rho * (PI * d * d / 4) * voidage * w * w


def main():
    print(f"// (Re, alpha, slip [m/s], beta [kg/s]) for d = {D} m, rho = {RHO} kg/m^3, mu = {MU} Pa s")
    for re in RES:
        for alpha in ALPHAS:
            # The slip that gives this Re, rounded to a double: the reference
            # is computed for that double exactly.
            w = float(Decimal(re) * dec(MU) / (dec(alpha) * dec(RHO) * dec(D)))
            beta = force(dec(D), dec(RHO), dec(MU), dec(alpha), dec(w)) / dec(w)
            print(f"({float(re)!r}, {alpha!r}, {w!r}, {float(beta)!r}),")


if __name__ == "__main__":
    main()
