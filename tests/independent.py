"""A compensatory-loop simulator written apart from :mod:`pvid_jax.synthetic`, for tests.

It shares none of that module's choices: scipy's first-order-hold discretisation of each
block on a 1/240 s grid (not Tustin on 1/600 s), a whole-sample delay buffer on that grid, a
plain sum of sines with random phases (no drift), first-order remnant at the pilot's
perceived error and second-order gusts at the output, generated as filtered white noise in
the time domain (so it aliases into the records, as unfiltered real noise does). The records
are every 20th grid sample. The truth (crossover, phase margin) is computed from the
continuous transfer functions by NumPy alone.
"""

import numpy as np
from scipy import signal

from pvid_jax.runs import stack_runs

DT = 1.0 / 12.0
FINE = 20
FREQUENCIES = np.array([0.3, 0.7, 1.2, 1.9, 2.7, 3.9, 5.6, 8.0, 11.0])  # rad/s
PLANT = ((1.0,), (1.0, 0.0))  # Yc = 1/s


def _pilot(Kp, TL, TI, wn, zeta):
    return Kp * wn**2 * np.array([TL, 1.0]), np.polymul([TI, 1.0], [1.0, 2 * zeta * wn, wn**2])


def _loop_response(pilot, tau, omega):
    s = 1j * omega
    (num, den), (pnum, pden) = pilot, PLANT
    return np.polyval(num, s) / np.polyval(den, s) * np.polyval(pnum, s) / np.polyval(pden, s) * np.exp(-s * tau)


def _crossover(pilot, tau):
    omega = np.geomspace(0.1, 100.0, 200_001)
    loop = _loop_response(pilot, tau, omega)
    k = np.argmax(np.abs(loop) < 1.0)  # the first crossing from above
    return omega[k], 180.0 + np.degrees(np.unwrap(np.angle(loop))[k])


def _shaped_noise(rng, n, h, bandwidths, rms):
    x = rng.standard_normal(n)
    for bandwidth in bandwidths:
        pole = np.exp(-bandwidth * h)
        x = signal.lfilter([1.0 - pole], [1.0, -pole], x)
    return rms * x / x.std()


def campaign(*, seed, crossovers, noise=0.3, output="vehicle", duration=85.485, warm_up=20.0, trim=0.0):
    """One run per entry of ``crossovers`` (the target crossover in rad/s, the condition being
    its value as text); per-run pilots drawn around TL 0.5 s, TI 1.2 s, wn 12 rad/s, zeta 0.3,
    tau 0.17 s, the gain set for the target crossover. ``noise`` scales the remnant (rms 0.5
    of the forcing's) and the gusts (0.33). ``output``: ``"vehicle"`` (y) or ``"pilot"`` (u).
    ``trim``: a constant the pilot adds to the stick from the start of the warm-up."""
    rng = np.random.default_rng(seed)
    h = DT / FINE
    n_fine = int(round((duration + warm_up) / h)) + 1
    t = np.arange(n_fine) * h
    runs = len(crossovers)
    pilots, delays, truth = [], [], []
    for wc in crossovers:
        spread = np.exp(rng.standard_normal(5) * [0.2, 0.2, 0.1, 0.2, 0.12])
        TL, TI, wn, zeta, tau = np.array([0.5, 1.2, 12.0, 0.3, 0.17]) * spread
        delay = max(1, int(round(tau / h)))
        tau = delay * h
        unit = _pilot(1.0, TL, TI, wn, zeta)
        Kp = 1.0 / abs(_loop_response(unit, 0.0, np.array([wc]))[0])
        pilot = _pilot(Kp, TL, TI, wn, zeta)
        wc_true, pm = _crossover(pilot, tau)
        pilots.append(pilot)
        delays.append(delay)
        truth.append({"wc": wc_true, "phase_margin_deg": pm, "tau": tau, "Kp": Kp, "TL": TL, "TI": TI, "wn": wn,
                      "zeta": zeta})
    amplitude = 1.0 / (1.0 + (FREQUENCIES / 2.0) ** 2)
    phase = rng.uniform(0.0, 2 * np.pi, (runs, FREQUENCIES.size))
    forcing = np.einsum("k,rkt->rt", amplitude, np.sin(FREQUENCIES[None, :, None] * t + phase[..., None]))
    forcing /= forcing.std(axis=1, keepdims=True)
    remnant = np.stack([_shaped_noise(rng, n_fine, h, [6.0], 0.5 * noise) for _ in range(runs)])
    gust = np.stack([_shaped_noise(rng, n_fine, h, [1.0, 1.0], 0.33 * noise) for _ in range(runs)])

    def discrete(tf):
        A, B, C, D, _ = signal.cont2discrete(signal.tf2ss(*tf), h, method="foh")
        return A, B[:, 0], C[0], D[0, 0]

    blocks = [discrete(p) for p in pilots]
    Ap, Bp, Cp, Dp = (np.stack([b[i] for b in blocks]) for i in range(4))
    Ac, Bc, Cc, Dc = discrete(PLANT)
    xp, xc = np.zeros((runs, Ap.shape[1])), np.zeros((runs, Ac.shape[0]))
    longest = max(delays)
    perceived = np.zeros((runs, longest + 1))  # a ring buffer of e + n_e
    lag = np.array(delays)
    rows = np.arange(runs)
    e, y, stick = np.zeros((runs, n_fine)), np.zeros((runs, n_fine)), np.zeros((runs, n_fine))
    for i in range(n_fine):
        v = perceived[rows, (i - lag) % (longest + 1)]  # e + n_e, tau earlier (0 before the start)
        u = np.einsum("rj,rj->r", Cp, xp) + Dp * v + trim
        stick[:, i] = u
        y[:, i] = xc @ Cc + Dc * u + gust[:, i]
        e[:, i] = forcing[:, i] - y[:, i]
        perceived[:, i % (longest + 1)] = e[:, i] + remnant[:, i]
        xp = np.einsum("rjk,rk->rj", Ap, xp) + Bp * v[:, None]
        xc = xc @ Ac.T + np.outer(u, Bc)
    record = slice(int(round(warm_up / h)), n_fine, FINE)
    measured = {"vehicle": y, "pilot": stick}[output]
    return stack_runs([{"input": e[r, record], "output": measured[r, record], "forcing": forcing[r, record]}
                       for r in range(runs)], dt=DT, names=[f"independent{r}" for r in range(runs)],
                      conditions=[f"{wc:g}" for wc in crossovers], truth=truth)
