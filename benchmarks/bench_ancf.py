"""Benchmark of the ANCF model (``python benchmarks/bench_ancf.py``, a few minutes).

1. Real-time factor of the paper case (Table I, bang-bang, 1 s) with the default settings.
2. Cost against the number of elements, 8 … 128, and its log-log slope.
3. Baseline: the same model with Exudyn's *default* solver settings, in the same process, on a
   short run (8 elements, a compressed bang-bang), and the cost ratio at equal accuracy: the
   errors of both against a dt = 2.5e-5 s reference; the tuned settings with the largest step
   that is at least as accurate as the baseline.
4. The defaults against the previous ones (GA rho 0.8, full Gauss integration of the
   cable, Newton tolerance 1e-3 of the force scale): speed (solve and wall time, best and
   median of 9, interleaved) and accuracy against a converged run (16 elements, dt 5e-5 s) on
   four cases: damped (Table I), undamped, a 0.2 kg payload, stick/slip friction
   (paper_table1_full, where the tolerance stays 1e-6 N).
5. Control: a Feedback run against the same model under a plain torque, and the
   cost of ``linearize("ancf")``.

Measured (2026-12-15, this 2-core machine, shared), section 4, previous -> default, wall time
(best of 9) and errors against the converged run (hub / tip, of the peak):

- damped:    65.5 -> 56.3 ms (1.165x), 2.58e-4 / 3.46e-3 -> 2.43e-4 / 3.28e-3
- undamped:  70.5 -> 61.3 ms (1.150x), 5.03e-3 / 7.41e-2 -> 4.73e-3 / 6.97e-2
- payload:   57.0 -> 49.1 ms (1.159x), 6.02e-4 / 1.52e-3 -> 5.94e-4 / 1.50e-3
- friction (rho 0.8 kept, tolerance 1e-6 N kept, reduced integration only): 137.8 -> 89.4 ms
  best (medians equal, the stick/slip runs vary most), 2.04e-3 / 1.14e-2 -> 1.48e-3 / 8.47e-3
  (with rho 1 the hub error doubled on the G = 3 friction case of tests/test_ancf.py).

Section 5 (measured 2026-12-15): PD Feedback (3 s, sample 1 ms) 279.6 ms solve at
the defaults against 245.6 ms for the same torque replayed as a TabulatedTorque (1.14 x; the
feedback's Newton tolerance falls to the 1e-6 N floor, since no torque scale is known before
the run: 5.33 against 3.98 Newton iterations per step); at the same tolerance 0.87 x, with
``saturation`` = 3.2 N m (tolerance from it) 0.76 x. linearize('ancf'): 1.2-1.6 ms, the first
call of a process about 0.8 s (importing python-control).

Timings on a shared 2-core machine vary by up to 2x between runs; compare numbers printed by
the same run only.
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from flm_exu import BangBang, LinkParams, simulate  # noqa: E402
from flm_exu.models import exudyn_adapter as X  # noqa: E402
from flm_exu.models.ancf import ANCFSettings, build_model, link_history  # noqa: E402

from _timing import best_interleaved, best_of  # noqa: E402  (benchmarks/)


def real_time_factor(p, repeats=7):
    PREVIOUS = dict(PREVIOUS_DEFAULTS, absolute_tolerance=X.newton_absolute_tolerance(
        p, BangBang(), 1.0, ANCFSettings().dt))
    print(f"== 1. paper case, default settings ({ANCFSettings().n_elements} elements, dt "
          f"{ANCFSettings().dt:g} s, GA rho {ANCFSettings().resolved_spectral_radius(p):g}), 1 s; "
          f"best of "
          f"{repeats}, interleaved with the other settings so that all see the same load")
    variants = {
        "default": {},
        "default, Newton atol 1e-6 N": {"absolute_tolerance": 1e-6},
        "previous default (GA rho 0.8, full integration)": PREVIOUS,
        "16 elements, dt 2.5e-4, atol 1e-6 (earlier default)":
            {"n_elements": 16, "dt": 2.5e-4, "absolute_tolerance": 1e-6},
        "dt 1e-3 (hub angle only)": {"dt": 1e-3},
    }
    best = best_interleaved({name: (lambda s=s: simulate("ancf", p, BangBang(), 1.0, s).check())
                             for name, s in variants.items()}, repeats)
    base = best["default"]
    for name, r in best.items():
        print(f"   {name:52s} wall {r.wall_time:.3f} s, RTF {r.real_time_factor:5.1f} "
              f"({r.real_time_factor / base.real_time_factor:.2f} x default), "
              f"{r.stats['newton_iterations'] / r.stats['steps']:.2f} Newton/step")
    print(f"   default: final hub angle {base.hub_angle[-1]:.6f} rad, max |tip| "
          f"{np.max(np.abs(base.tip_deflection)) * 1e3:.3f} mm, energy residual "
          f"{base.relative_energy_residual:.1e} of the input work; {base.message}")


def cost_vs_elements(p, t_end=0.5):
    print(f"== 2. cost against elements (default dt, t_end {t_end} s)")
    ns, walls = [8, 16, 32, 64, 128], []
    for n in ns:
        r = best_of(2 if n <= 32 else 1,
                    lambda: simulate("ancf", p, BangBang(), t_end, {"n_elements": n}).check())
        walls.append(r.stats["solve_time"])
        per_step = r.stats["newton_iterations"] / r.stats["steps"]
        print(f"   n = {n:4d}: solve {r.stats['solve_time']:.3f} s, wall {r.wall_time:.3f} s, "
              f"RTF {t_end / r.wall_time:.2f}, {per_step:.2f} Newton/step, "
              f"{r.stats['jacobian_updates']} Jacobians")
    slope = np.polyfit(np.log(ns), np.log(walls), 1)[0]
    slope_hi = np.polyfit(np.log(ns[2:]), np.log(walls[2:]), 1)[0]
    print(f"   log-log slope of solve time: {slope:.2f} over 8..128, {slope_hi:.2f} over 32..128")


def _errors(t, theta, tip, ref):
    th = np.interp(ref.t, t, theta)
    w = np.interp(ref.t, t, tip)
    return (np.max(np.abs(th - ref.hub_angle)) / np.max(np.abs(ref.hub_angle)),
            np.max(np.abs(w - ref.tip_deflection)) / np.max(np.abs(ref.tip_deflection)))


def baseline(p, n=8):
    # the paper's drive compressed: at rest for 10 ms (where Exudyn's default absolute
    # tolerance 1e-10 cannot be met), then +-0.3 N m for 20 ms each
    drive = BangBang(amplitude=0.3, t_on=0.01, t_switch=0.03, t_off=0.05)
    t_end, dt = 0.06, 1e-3
    print(f"== 3. baseline: Exudyn's default solver settings, {n} elements, bang-bang "
          f"10/30/50 ms, t_end {t_end} s, initial dt {dt} s")
    for label, q in (("paper case (zeta 0.01)", p),
                     ("undamped (zeta 0)", p.replace(damping_ratio=0.0))):
        ref = simulate("ancf", q, drive, t_end, ANCFSettings(
            n_elements=n, dt=2.5e-5, integrator="trapezoidal", output_step=5e-4)).check()
        # adaptive steps: the torque is evaluated at the solver's own times
        model = build_model(q, ANCFSettings(n_elements=n, dt=dt), drive, torque_sampling="exact")
        sim, solver = X.default_solver_settings(dt, t_end)
        status = X.run_dynamic(model.mbs, sim, solver, owner="settings")
        st = status.stats
        print(f"   {label}: defaults {status.wall_time:.2f} s wall, {st['steps']} steps "
              f"(planned {st['planned_steps']}), reached t = {st['reached_time']:.4g} s, "
              f"{st['newton_iterations']} Newton iterations")
        if abs(st["reached_time"] - t_end) > 1e-9:
            print("      -> Exudyn's defaults fail (the step shrinks to its 1e-8 s minimum); "
                  "no accuracy to compare")
            continue
        data = np.asarray(model.mbs.GetSensorStoredData(model.drive.sensors["hub"]))
        tip = link_history(model)[0][:, -1, :2]          # last node (x, y): the tip position
        theta = data[:, 3]
        e_th, e_w = _errors(data[:, 0], theta,
                            -np.sin(theta) * tip[:, 0] + np.cos(theta) * tip[:, 1], ref)
        print(f"      defaults error against a dt = 2.5e-5 s reference: hub {e_th:.1e}, "
              f"tip {e_w:.1e} (of peak); its steps grow back to {dt:g} s once the torque is on, "
              f"and a load function read at the step end shifts each switch by half a step")
        for dt_t in (1e-3, 5e-4, 2.5e-4, 1.25e-4, 6.25e-5):
            r = best_of(3, lambda: simulate("ancf", q, drive, t_end, ANCFSettings(
                n_elements=n, dt=dt_t, max_step_fraction=None)).check())
            f_th, f_w = _errors(r.t, r.hub_angle, r.tip_deflection, ref)
            print(f"      tuned dt {dt_t:.3g}: {r.stats['solve_time']:.4f} s, hub {f_th:.1e}, "
                  f"tip {f_w:.1e}")
            if f_th <= e_th and f_w <= e_w:
                print(f"      -> equal accuracy: the tuned settings are "
                      f"{status.wall_time / r.stats['solve_time']:.0f}x faster than the defaults")
                break


PREVIOUS_DEFAULTS = {"spectral_radius": 0.8, "reduced_integration": False}


def against_previous_defaults(repeats=9):
    print(f"== 4. defaults against the previous ones {PREVIOUS_DEFAULTS} (and Newton tolerance "
          f"1e-3 of the force scale); best / median of {repeats}, interleaved; errors against "
          f"16 elements, dt 5e-5 s, in the max norm over the peak")
    t1 = LinkParams.from_preset("paper_table1")
    cases = {"damped (Table I)": t1, "undamped": t1.replace(damping_ratio=0.0),
             "payload 0.2 kg": t1.replace(payload_mass=0.2),
             "friction (paper_table1_full)": LinkParams.from_preset("paper_table1_full")}
    rel = lambda a, b: np.max(np.abs(a - b)) / np.max(np.abs(b))  # noqa: E731
    for name, q in cases.items():
        drive, t_end = BangBang(), 1.0
        ref = simulate("ancf", q, drive, t_end, {"n_elements": 16, "dt": 5e-5,
                                                 "spectral_radius": 1.0}).check()
        old = dict(PREVIOUS_DEFAULTS)
        if q.friction_torque == 0:
            old["absolute_tolerance"] = X.newton_absolute_tolerance(q, drive, t_end,
                                                                    ANCFSettings().dt)
        runs = {"previous": old, "default": {}}
        solve, wall, last = {k: [] for k in runs}, {k: [] for k in runs}, {}
        for _ in range(repeats):
            for k, s in runs.items():
                r = simulate("ancf", q, drive, t_end, s).check()
                solve[k].append(r.stats["solve_time"])
                wall[k].append(r.wall_time)
                last[k] = r
        print(f"   {name}:")
        for k, r in last.items():
            print(f"      {k:9s} solve {min(solve[k]) * 1e3:6.1f} ms (median "
                  f"{np.median(solve[k]) * 1e3:6.1f}), wall {min(wall[k]) * 1e3:6.1f} ms, "
                  f"{r.stats['newton_iterations'] / r.stats['steps']:.2f} Newton/step; error "
                  f"hub {rel(r.hub_angle, ref.hub_angle):.2e}, tip "
                  f"{rel(r.tip_deflection, ref.tip_deflection):.2e}, energy residual "
                  f"{r.relative_energy_residual:.1e}")
        print(f"      speed-up: solve {min(solve['previous']) / min(solve['default']):.3f} x "
              f"(median {np.median(solve['previous']) / np.median(solve['default']):.3f} x), "
              f"wall {min(wall['previous']) / min(wall['default']):.3f} x")


def control_costs(repeats=7):
    """Section 5: a Feedback run against the same model under a plain torque, and
    the cost of the linear plant."""
    from flm_exu import TabulatedTorque, linearize
    from flm_exu.drives import Feedback

    p = LinkParams.from_preset("paper_table1")
    print(f"== 5. control: PD Feedback (sample 1 ms) against the same model under the same "
          f"torque replayed as a TabulatedTorque (3 s; best of {repeats}, interleaved)")

    def pd(saturation=None):
        return Feedback(lambda t, y: 6.4 * (0.5 - y["hub_angle"]) - 0.7 * y["hub_rate"],
                        outputs=("hub_angle", "hub_rate"), sample_time=1e-3,
                        saturation=saturation)

    first = simulate("ancf", p, pd(), 3.0, {"output_step": None}).check()
    replay = TabulatedTorque(times=tuple(first.t), torques=tuple(first.extra["applied_torque"]))
    atol = X.newton_absolute_tolerance(p, replay, 3.0, ANCFSettings().dt,
                                       fraction=X.ANCF_NEWTON_FORCE_FRACTION)
    calls = {
        "feedback, defaults (tolerance floor 1e-6 N)": lambda: simulate("ancf", p, pd(), 3.0),
        "feedback, saturation 3.2 N m (tolerance from it)":
            lambda: simulate("ancf", p, pd(3.2), 3.0),
        f"feedback, tolerance {atol:.2g} N": lambda: simulate(
            "ancf", p, pd(), 3.0, {"absolute_tolerance": atol}),
        "plain torque (replay), defaults": lambda: simulate("ancf", p, replay, 3.0),
        "plain torque (replay), tolerance 1e-6 N": lambda: simulate(
            "ancf", p, replay, 3.0, {"absolute_tolerance": 1e-6}),
    }
    best = best_interleaved(calls, repeats)
    base = best["plain torque (replay), defaults"].stats["solve_time"]
    for name, r in best.items():
        r.check()
        print(f"   {name:50s} solve {r.stats['solve_time'] * 1e3:6.1f} ms "
              f"({r.stats['solve_time'] / base:.2f} x the replay), "
              f"{r.stats['newton_iterations'] / r.stats['steps']:.2f} Newton/step")
    same = (best["feedback, defaults (tolerance floor 1e-6 N)"].stats["solve_time"]
            / best["plain torque (replay), tolerance 1e-6 N"].stats["solve_time"])
    print(f"   feedback / plain torque at the same tolerance 1e-6 N: {same:.2f} x")
    walls = []
    for _ in range(repeats):
        start = time.perf_counter()
        linearize("ancf", p, outputs=("hub_angle", "endpoint"))
        walls.append(time.perf_counter() - start)
    print(f"   linearize('ancf', paper_table1, 8 elements): best {min(walls) * 1e3:.1f} ms, "
          f"median {np.median(walls) * 1e3:.1f} ms, first call of the process "
          f"{walls[0] * 1e3:.0f} ms (it imports python-control; under 1 s)")


def main():
    p = LinkParams.from_preset("paper_table1")
    start = time.perf_counter()
    real_time_factor(p)
    cost_vs_elements(p)
    baseline(p)
    against_previous_defaults()
    control_costs()
    print(f"(total {time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    import sys
    if sys.argv[1:] == ["4"]:      # section 4 alone (a minute)
        against_previous_defaults()
    elif sys.argv[1:] == ["5"]:    # section 5 alone (half a minute)
        control_costs()
    else:
        main()
