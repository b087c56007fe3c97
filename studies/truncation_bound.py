"""Calibration of the AMM's a-posteriori truncation bound (docs/calibration.md, "The
truncation bound"): on random links and drives, the bound against the truncation
companion's estimate (the check without the bound) and against the true error (the same
case with 16 modes).

    python studies/truncation_bound.py [--cases 60] [--seed 2026]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import warnings

import numpy as np

from flm_exu import BangBang, LinkParams, simulate
from flm_exu.drives import TabulatedTorque
from flm_exu.models.amm import checks

OFF = {"max_stiffening_error": None, "max_form_error": None}


def draw(rng: np.random.Generator, paper: LinkParams):
    """One random case: (params, drive, t_end, settings)."""
    length = float(np.exp(rng.uniform(np.log(0.3), np.log(2.0))))
    thickness = rng.uniform(1.5e-3, 6e-3)
    width = rng.uniform(0.01, 0.04)
    p = dataclasses.replace(paper, length=length, thickness=thickness, width=width,
                            second_moment=width * thickness**3 / 12.0)
    link = p.link_mass
    payload = 0.0 if rng.random() < 0.4 else float(rng.uniform(0.0, 2.0)) * link
    p = dataclasses.replace(
        p, payload_mass=payload,
        payload_inertia=float(rng.uniform(0.0, 1.0)) * payload * 0.02**2,
        payload_offset=float(rng.uniform(0.0, 0.05)) if payload and rng.random() < 0.5 else 0.0,
        hub_inertia=paper.hub_inertia * float(np.exp(rng.uniform(np.log(0.1), np.log(100)))),
        damping_ratio=0.0 if rng.random() < 0.2 else float(rng.uniform(0.002, 0.05)))
    inertia = p.hub_inertia + p.link_inertia
    # a torque for a peak rate of 0.02-1.5 x the first clamped frequency's scale over the run
    omega_c = 3.516 * math.sqrt(p.bending_stiffness / (p.mass_per_length * length**4))
    period = 2 * math.pi / omega_c
    rate = float(np.exp(rng.uniform(np.log(0.01), np.log(0.8)))) * omega_c
    on, switch = period * rng.uniform(0.1, 2.0), period * rng.uniform(0.5, 4.0)
    amplitude = rate * inertia / switch
    if rng.random() < 0.7:
        drive = BangBang(amplitude, on, on + switch, on + 2 * switch)
    else:
        ramp = period * rng.uniform(0.05, 1.0)
        times = np.cumsum([0.0, on, ramp, switch, ramp, switch, ramp])
        drive = TabulatedTorque(times=tuple(times),
                                torques=(0.0, 0.0, amplitude, amplitude, -amplitude,
                                         -amplitude, 0.0))
    t_end = float(on + 2 * switch + period * rng.uniform(0.5, 3.0))
    settings = {"n_modes": int(rng.integers(1, 7)),
                "geometric_stiffening": bool(rng.random() < 0.3),
                "output_step": min(1e-3, period / 20)}
    return p, drive, t_end, settings


def _near(rng: np.random.Generator, paper: LinkParams):
    """The paper link, 0.6-1.6 m, payload 0 or up to 0.1 kg, the paper's bang-bang at
    0.05-0.4 N m, 2 modes, the defaults' stiffening (off): the truncation near 0.1."""
    p = dataclasses.replace(paper, length=float(rng.uniform(0.6, 1.6)),
                            payload_mass=0.0 if rng.random() < 0.5 else
                            float(rng.uniform(0.0, 0.1)))
    drive = BangBang(float(rng.uniform(0.05, 0.4)), 0.2, 0.5, 0.8)
    return p, drive, 1.0, {"n_modes": 2, "geometric_stiffening": False,
                           "output_step": 1e-3}


def relative(tip, reference) -> float:
    return float(np.max(np.abs(tip - reference)) / np.max(np.abs(reference)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=60)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--near", action="store_true",
                        help="the paper link with 2 modes near the check's bound instead")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    paper = LinkParams.from_preset("paper_table1")
    if args.near:
        global draw
        draw = _near
    bound_of = checks._bound_of
    rows = []
    warnings.simplefilter("ignore")
    for i in range(args.cases):
        p, drive, t_end, settings = draw(rng, paper)
        s = dict(settings, **OFF)
        checks._bound_of = bound_of
        run = simulate("amm", p, drive, t_end, s)
        note = run.stats.get("truncation_note", "")
        checks._bound_of = lambda *a: math.inf
        companion = simulate("amm", p, drive, t_end, s)
        checks._bound_of = bound_of
        ref = simulate("amm", p, drive, t_end, dict(s, n_modes=16, max_truncation_error=None,
                                                    max_deflection=None))
        n = min(len(run.t), len(ref.t))
        true = relative(np.asarray(run.tip_deflection)[:n], np.asarray(ref.tip_deflection)[:n])
        bound = run.stats.get("truncation_error") if note.startswith("bounded") else None
        raw, why = _raw_bound(p, drive, t_end, s, run)
        est = companion.stats.get("truncation_error")
        rows.append((i, settings["n_modes"], p.length, p.payload_mass / p.link_mass,
                     settings["geometric_stiffening"], raw, est, true, bool(bound is not None),
                     run.success, companion.success))
        print(f"{i:3d} n={settings['n_modes']} L={p.length:.2f} m_p/m={rows[-1][3]:.2f} "
              f"stiff={int(settings['geometric_stiffening'])} bound={raw:.3g} "
              f"companion={est if est is None else round(est, 4)} true={true:.3g} "
              f"skipped={rows[-1][8]} ok={run.success}/{companion.success} {why}", flush=True)
    finite = [r for r in rows if math.isfinite(r[5]) and r[6] is not None]
    print(f"\n{len(rows)} cases; bound finite on {len(finite)}; skipped {sum(r[8] for r in rows)}")
    below_est = [r for r in finite if r[5] < r[6]]
    below_true = [r for r in finite if r[5] < r[7]]
    print("bound < companion estimate:", [(r[0], round(r[5], 4), round(r[6], 4)) for r in below_est])
    print("bound < true error:", [(r[0], round(r[5], 4), round(r[7], 4)) for r in below_true])
    skipped = [r for r in rows if r[8]]
    print("skipped where the companion failed:", [r[0] for r in skipped if not r[10]])
    if finite:
        ratio = [r[5] / r[7] for r in finite if r[7] > 1e-3]
        print(f"bound / true error (true > 1e-3): min {min(ratio):.3g}, median "
              f"{np.median(ratio):.3g}")
        ratio = [r[5] / r[6] for r in finite if r[6] > 1e-3]
        print(f"bound / companion estimate (estimate > 1e-3): min {min(ratio):.3g}, median "
              f"{np.median(ratio):.3g}")


def _raw_bound(p, drive, t_end, settings, run) -> float:
    """The bound itself (also where it exceeds the check's bound)."""
    from flm_exu.models.amm.drives import drive_plan
    from flm_exu.models.amm.settings import AMMSettings
    from flm_exu.models.amm.system import build_system

    st = AMMSettings(**settings)
    if drive.prescribed:
        return math.inf, "prescribed"
    system = build_system(p, st, "hub")
    plan = drive_plan(drive, st, t_end)
    return checks.truncation_bound(system, plan.grid, np.asarray(run.t, dtype=float),
                                   np.asarray(run.tip_deflection),
                                   np.asarray(run.hub_rate, dtype=float))


if __name__ == "__main__":
    main()
