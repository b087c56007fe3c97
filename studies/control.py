"""Report of the control study: figures (PNG + PDF + CSV) and reports/CONTROL.md.

Called by the runner as ``report(study, run, out_dir, coarse)`` with the finished torque
cases (bang-bang, ZV, ZVD over the payload). The linear plants are built here
(:func:`flm_exu.linearize`), and the Feedback runs (PD, step LQG, two-degree-of-freedom LQG)
are simulated here with :func:`flm_exu.simulate`: a Feedback drive holds code, so it cannot be
a cached study case. The two-degree-of-freedom LQG's loop (broken at the plant input) is
analysed on the discretised AMM, CMS and ANCF plants: closed-loop damping of the first
flexible mode, gain and phase margins, the sensitivity peak max|S|.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from flm_exu import (MODELS, BangBang, Feedback, LinkParams, linearize,
                     natural_frequencies, shape_input, simulate)
from flm_exu.control import lqg_controller
from flm_exu.drives import drive_from_dict
from flm_exu.figures import fixed_layout, new_figure, save_figure, style
from flm_exu.study import (markdown_table, record_result_timing, record_timing, report_step,
                           write_csv, write_text)

SHAPERS = {"bang_bang": "bang-bang", "zv": "ZV-shaped", "zvd": "ZVD-shaped"}
#: models the report needs among the run's (``flm-study run control --models`` must include
#: them, checked before any case runs): the inputs are compared on the nonlinear ANCF runs
REPORT_MODELS = ("ancf",)
#: the outputs of the two-degree-of-freedom LQG's plants (measured ones and the weighted rate)
LOOP_OUTPUTS = ("hub_angle", "root_strain", "hub_rate", "tip_deflection")


def _settings(study, model: str, coarse: bool) -> dict:
    """The study's numerical settings of a model (the coarse ones on top in CI)."""
    d = study.definition
    return {**d.get("settings", {}).get(model, {}),
            **(d.get("coarse", {}).get("settings", {}).get(model, {}) if coarse else {})}


def _save(fig, out: Path, name: str, data, **layout) -> str:
    """Write the figure as PNG and PDF and its data as CSV; returns the name."""
    frame = data if isinstance(data, pd.DataFrame) else pd.DataFrame(
        {k: pd.Series(np.asarray(v)) for k, v in data.items()})
    fixed_layout(fig, **layout)
    save_figure(fig, out / name)
    write_csv(frame, out / f"{name}.csv", index=False)
    return name


def residual_rms(result, window) -> float:
    """RMS of the tip deflection over the window [t0, t1] [m] (after the manoeuvre)."""
    mask = (result.t >= window[0]) & (result.t <= window[1])
    return float(np.sqrt(np.mean(result.tip_deflection[mask] ** 2)))


def _rhp_zero(G) -> float:
    """Smallest real right-half-plane zero of the SISO torque -> endpoint channel [rad/s]
    (nan if none)."""
    import control as ct

    z = np.asarray(ct.zeros(G))
    real = z[np.abs(z.imag) <= 1e-6 * np.maximum(np.abs(z), 1.0)].real
    real = real[real > 0]
    return float(real.min()) if real.size else float("nan")


def _plants(study, coarse: bool, payloads):
    """linearize(model, p, outputs=(hub_angle, endpoint)) per model and payload, and its
    wall time [s]."""
    plants = {}
    for model in MODELS:
        for mass in payloads:
            p = LinkParams.from_preset(study.definition.get("preset", "paper_table1")
                                       ).replace(payload_mass=float(mass))
            report_step(f"linear plant: {model}, payload {float(mass):g} kg")
            start = time.perf_counter()
            G = linearize(model, p, outputs=("hub_angle", "endpoint"),
                          settings=_settings(study, model, coarse) or None)
            plants[model, float(mass)] = (G, time.perf_counter() - start)
            # its time to the study's timings file (not tracked), not to plants.csv
            record_timing(f"linearize {model}, payload {float(mass):g} kg", model,
                          plants[model, float(mass)][1])
    return plants


def _bode(plants, payloads, f_range, out, points: int = 1500):
    """Two figures: torque -> hub angle, torque -> endpoint, one column per payload, on
    ``points`` log-spaced frequencies."""
    import control as ct

    f = np.logspace(np.log10(f_range[0]), np.log10(f_range[1]), int(points))
    w = 2 * np.pi * f
    names = []
    for k, channel in enumerate(("hub_angle", "endpoint")):
        report_step(f"figure bode_{channel}: frequency responses")
        unit = "rad" if channel == "hub_angle" else "m"
        fig, axes = new_figure(2, len(payloads), figsize=(4.2 * len(payloads), 6.0),
                               sharex=True, squeeze=False)
        data = {"f_Hz": f}
        for j, mass in enumerate(payloads):
            for model in MODELS:
                G = plants[model, float(mass)][0][k, 0]
                resp = ct.frequency_response(G, w)
                h = np.asarray(resp.complex).ravel()
                mag = np.abs(h)
                phase = np.degrees(np.unwrap(np.angle(h)))
                # bring the phase of the double integrator to -180 deg at low frequency
                phase -= 360.0 * np.round((phase[0] + 180.0) / 360.0)
                axes[0, j].loglog(f, mag, **style(model))
                axes[1, j].semilogx(f, phase, **style(model))
                data[f"mag_{model}_{mass:g}kg"] = mag
                data[f"phase_deg_{model}_{mass:g}kg"] = phase
            axes[0, j].set(title=f"payload {mass:g} kg", ylabel=f"|G| [{unit}/(N m)]")
            axes[1, j].set(xlabel="frequency f [Hz]", ylabel="phase [deg]")
            for ax in axes[:, j]:
                ax.grid(alpha=0.3, which="both")
        axes[0, 0].legend(fontsize=8)
        fig.suptitle(f"Bode plot: torque → {channel.replace('_', ' ')}")
        report_step(f"figure bode_{channel}: drawing")
        names.append(_save(fig, out, f"bode_{channel}", data, left=0.9, wspace=0.8,
                           hspace=0.4, suptitle=True))
    return names


def _pole_zero(plants, payloads, out):
    """Poles and endpoint zeros per model at payload 0 (figure), RHP zero per payload (table)."""
    import control as ct

    fig, axes = new_figure(1, len(MODELS), figsize=(4.2 * len(MODELS), 4.0), squeeze=False)
    data = {}
    limit = 2 * np.pi * 80.0        # [rad/s] the first modes and the first RHP zero
    for i, model in enumerate(MODELS):
        G = plants[model, float(payloads[0])][0]
        poles = np.asarray(ct.poles(G))
        z_end = np.asarray(ct.zeros(G[1, 0]))
        z_hub = np.asarray(ct.zeros(G[0, 0]))
        ax = axes[0, i]
        for values, marker, label in ((poles, "x", "poles"), (z_hub, "s", "zeros: hub angle"),
                                      (z_end, "o", "zeros: endpoint")):
            near = values[np.abs(values) < limit]
            ax.plot(near.real, near.imag, marker, mfc="none", label=label,
                    color=style(model)["color"] if marker == "x" else None)
            data[f"{label.replace(': ', '_').replace(' ', '_')}_{model}_re"] = values.real
            data[f"{label.replace(': ', '_').replace(' ', '_')}_{model}_im"] = values.imag
        ax.axvline(0.0, color="0.5", lw=0.8)
        ax.set(title=style(model)["label"], xlabel="Re s [1/s]", ylabel="Im s [rad/s]",
               xlim=(-limit, limit), ylim=(-limit, limit))
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="lower left")
    fig.suptitle(f"pole-zero maps, payload {payloads[0]:g} kg (|s| < 2π·80 Hz)")
    name = _save(fig, out, "pole_zero", data, left=0.9, wspace=0.8, suptitle=True)
    rows = []
    for model in MODELS:
        for mass in payloads:
            G, wall = plants[model, float(mass)]
            poles = np.asarray(ct.poles(G))
            # rigid-body poles: |s| below 1e-2 rad/s (the FE plants give ~1e-4 numerically;
            # the first flexible mode is at ~60 rad/s)
            rigid = np.abs(poles) < 1e-2
            flexible = np.sort(np.abs(poles[~rigid]))[::2] / (2 * np.pi)
            hub_zeros = np.asarray(ct.zeros(G[0, 0]))
            rows.append({"model": model, "payload [kg]": float(mass), "states": G.nstates,
                         "f1 [Hz]": flexible[0], "f2 [Hz]": flexible[1],
                         "poles at 0": int(np.sum(rigid)),
                         "RHP zero, endpoint [rad/s]": _rhp_zero(G[1, 0]),
                         "max Re zero, hub angle [1/s]": float(hub_zeros.real.max())})
    return name, pd.DataFrame(rows)


def _robustness_table(rob: pd.DataFrame) -> pd.DataFrame:
    """One row per model and payload: the three residuals [mm] and the shaped / plain."""
    mm = rob.pivot_table(index=["model", "payload [kg]"], columns="input",
                         values="residual RMS [mm]")
    table = pd.DataFrame({f"{name} [mm]": mm[name] for name in SHAPERS.values() if name in mm})
    for name in ("ZV-shaped", "ZVD-shaped"):
        if name in mm and "bang-bang" in mm:
            table[f"{name} / bang-bang [-]"] = mm[name] / mm["bang-bang"]
    return table.reset_index()


def _findings(pz, comparison, rob, margins, c) -> list[str]:
    """A few sentences with the study's numbers (markdown bullets)."""
    out = []
    rng = pz.groupby("model")["RHP zero, endpoint [rad/s]"].agg(["min", "max"])
    f1 = pz["f1 [Hz]"]
    amm_modes = (int(pz[pz["model"] == "amm"]["states"].iloc[0]) - 2) // 2
    out.append("- Every plant's endpoint channel is non-minimum phase: a real RHP zero at "
               + ", ".join(f"{m} {rng.loc[m, 'min']:.1f}–{rng.loc[m, 'max']:.1f} rad/s"
                           for m in rng.index)
               + f" over the payloads (first flexible mode {f1.min():.2f}–{f1.max():.2f} Hz, "
               f"{2 * np.pi * f1.min():.0f}–{2 * np.pi * f1.max():.0f} rad/s); the hub-angle "
               "channel is minimum phase in all. The FE plants agree on the zero; the AMM "
               f"with its {amm_modes} modes puts it higher: a modal plant approaches the zero "
               "from above as modes are added (VALIDATION.md holds the plants' zeros against "
               "each other).")
    by = comparison.set_index("input")
    ratio = by["residual / bang-bang [-]"]
    out.append(f"- On the nonlinear ANCF model the ZV shaper leaves {ratio['ZV-shaped']:.3g} "
               f"and the ZVD {ratio['ZVD-shaped']:.3g} of the plain bang-bang's residual "
               "vibration, with the rigid final angle kept (same net impulse) and the input "
               "longer by the shaper's duration.")
    pd_name = next(n for n in by.index if n.startswith("PD"))
    lqr_name = next(n for n in by.index if n.startswith("step LQG"))
    out.append(f"- The PD on the hub angle reaches its set-point (final error "
               f"{abs(by.loc[pd_name, 'final hub angle [rad]'] - 0.664622):.1e} rad) but "
               f"leaves {ratio[pd_name]:.2f} of the bang-bang's residual: it does not see the "
               f"link. The step LQG (hub angle and tip deflection) designed on the AMM plant, "
               f"run on the nonlinear model, leaves {ratio[lqr_name]:.2f} (final error "
               f"{abs(by.loc[lqr_name, 'final hub angle [rad]'] - 0.664622):.1e} rad): a step "
               f"of the set-point kicks the link (tip peak "
               f"{by.loc[lqr_name, 'peak |tip deflection| [mm]']:.0f} mm).")
    dof = [n for n in by.index if n.startswith("2-DOF")]
    m = margins.set_index("plant")
    design, fe = m.loc["amm (design)"], m.loc[["cms", "ancf"]]
    mism = m.drop(index=["amm (design)", "cms", "ancf"])
    runs = "; ".join(
        f"{n.split('), ')[1]}: {ratio[n]:.2f} of the bang-bang's residual "
        f"({by.loc[n, 'residual RMS tip %g-%g s [mm]' % tuple(c['residual_window'])]:.3g} mm), "
        f"{ratio[n] / ratio[lqr_name]:.2f} of the step LQG's, tip peak "
        f"{by.loc[n, 'peak |tip deflection| [mm]']:.1f} mm, peak torque "
        f"{by.loc[n, 'peak |torque| [N m]']:.2f} N m, hub within 1 % from "
        f"{by.loc[n, 'hub settled to 1 % at [s]']:.2f} s" for n in dof)
    out.append(f"- The two-degree-of-freedom LQG (the bang-bang as feedforward, an LQG on the "
               f"hub encoder and the root strain gauge for the deviation from its rigid "
               f"motion) damps the first flexible mode: closed-loop ζ₁ "
               f"{design['closed-loop ζ1 [-]']:.2f} on the design plant (AMM), "
               + ", ".join(f"{k} {v:.2f}" for k, v in fe["closed-loop ζ1 [-]"].items())
               + f" (open loop {design['open-loop ζ1 [-]']:.2f}); margins at the plant input "
               f"GM {design['gain margin [dB]']:.1f} dB, PM {design['phase margin [deg]']:.0f}°, "
               f"max|S| {design['max|S| [-]']:.2f} on the design plant, GM "
               f"{fe['gain margin [dB]'].min():.1f} dB, PM {fe['phase margin [deg]'].min():.0f}°, "
               f"max|S| {fe['max|S| [-]'].max():.2f} at worst on CMS and ANCF. On the nonlinear "
               f"ANCF model: {runs}. What is left in the window is mostly the hub's last "
               f"settling (the closed-loop poles below 5 Hz in the figure), not the first "
               f"flexible mode.")
    if len(mism):
        cases = "; ".join(f"{name.replace('ancf, ', '').replace('_', ' ')}: "
                          + (f"max|S| {row['max|S| [-]']:.2f}, "
                             f"ζ₁ {row['closed-loop ζ1 [-]']:.2f}"
                             if row["closed loop stable"] else "unstable")
                          for name, row in mism.iterrows())
        out.append(f"- Model mismatch (the design in loop with the linear ANCF plant of "
                   f"another link): {cases}. The LQG controls the design plant's modes 2 to "
                   f"{int(c['lqg_n_modes'])} by its model of them; a link whose higher modes "
                   "sit elsewhere (a length off by 10 %, a payload of 50 g) can be "
                   "destabilised (the table below gives where max|S| peaks). This design is "
                   "not robust to such errors; robustness needs a roll-off of the compensator "
                   "above the first mode or a collocated law (strain-rate feedback), not a "
                   "sharper model, and is not what this study shows.")
    table = _robustness_table(rob)
    heavy = table[table["payload [kg]"] == table["payload [kg]"].max()]
    for _, row in heavy.iterrows():
        light = table[(table["model"] == row["model"]) & (table["payload [kg]"] == 0.0)]
        at_0 = ", ".join(f"{k} {light[f'{k}-shaped / bang-bang [-]'].iloc[0]:.3g}"
                         for k in ("ZV", "ZVD"))
        zv, zvd = row["ZV-shaped / bang-bang [-]"], row["ZVD-shaped / bang-bang [-]"]
        out.append(f"- {row['model']}, shapers for 0 kg at {row['payload [kg]']:g} kg: ZV "
                   f"{zv:.2f}, ZVD {zvd:.2f} of the bang-bang's residual (at 0 kg: {at_0}): "
                   + ("the ZVD is the more robust." if zvd < zv else "the ZV does better."))
    out.append("- The plain bang-bang's own residual is not monotonic in the payload: its "
               "0.3 s pulses nearly cancel a mode whose period fits them, so compare the "
               "shaped inputs with it at the same payload (right panel).")
    return out


def _pd_drive(c) -> Feedback:
    kp, kd = c["pd_gains"]
    r = c["setpoint"]
    return Feedback(lambda t, y: kp * (r - y["hub_angle"]) - kd * y["hub_rate"],
                    outputs=("hub_angle", "hub_rate"), sample_time=c["sample_time"])


def _lqr_drive(p, c, settings):
    """LQG on the AMM plant (hub angle and tip deflection measured, a Kalman predictor for
    the modal states), as a Feedback for the nonlinear model."""
    G = linearize("amm", p, outputs=("hub_angle", "tip_deflection", "endpoint"),
                  settings=settings or None)
    law = lqg_controller(G, ("hub_angle", "tip_deflection"), c["sample_time"],
                         weights=dict(c["lqr_weights"]), torque_weight=c["lqr_torque_weight"],
                         setpoint={"hub_angle": c["setpoint"]})
    return law.feedback(saturation=c.get("lqr_saturation")), law


class TwoDofLQG:
    """Bang-bang feedforward plus an LQG on the deviation from the bang-bang's rigid motion.

    u_k = u_ff(t_k) − K (x̂_k − x_r(t_k)), clipped to ±``limit``; x_r(t) is the rigid-body
    motion of the feedforward torque (θ_r, θ̇_r of J = ``params.rigid_inertia``, the flexible
    states 0), x̂ the stationary Kalman predictor of :func:`~flm_exu.control.lqg_controller`
    x̂_{k+1} = Φ x̂_k + Γ u_k + L (y_k − C_m x̂_k), fed the torque actually applied (after the
    limit: the estimate does not wind up while the motor saturates). Without feedforward it
    is the LQG ``law`` itself (u = −K x̂ about the final angle), so the loop broken at the plant
    input is the LQG's: its margins are those of ``law.system``. A Feedback controller (called
    once a sample; ``reset()`` at t = 0).
    """

    def __init__(self, plant, law, measured, feedforward: BangBang, params, limit=None):
        import control as ct

        T = law.sample_time
        Gd = ct.c2d(plant, T, "zoh")
        labels = list(plant.output_labels)
        self.Phi, self.Gam = np.asarray(Gd.A), np.asarray(Gd.B)[:, 0]
        self.Cm = np.asarray(Gd.C)[[labels.index(n) for n in measured]]
        self.K, self.L = np.asarray(law.gains[0])[0], np.asarray(law.gains[1])
        self.outputs, self.sample_time = tuple(measured), T
        self.feedforward, self.limit = feedforward, limit
        states = list(plant.state_labels)
        self.rigid = (states.index("theta"), states.index("theta_dot"))
        self.inertia = params.rigid_inertia / params.gear_ratio   # θ̈ = G u / J
        self.reset()

    def reset(self) -> None:
        self.x = np.zeros(self.Phi.shape[0])

    def __call__(self, t, y) -> float:
        angle, rate = self.feedforward.rigid_body_motion(self.inertia, t)
        error = self.x.copy()
        error[self.rigid[0]] -= angle
        error[self.rigid[1]] -= rate
        u = float(self.feedforward.torque(t)) - float(self.K @ error)
        if self.limit is not None:
            u = min(max(u, -self.limit), self.limit)
        measured = np.array([y[n] for n in self.outputs])
        self.x = self.Phi @ self.x + self.Gam * u + self.L @ (measured - self.Cm @ self.x)
        return u


def _lqg_design(p, c, settings):
    """The two-degree-of-freedom LQG's design: (AMM plant, lqg_controller law)."""
    amm = {**(settings or {}), "n_modes": int(c["lqg_n_modes"])}
    G = linearize("amm", p, outputs=LOOP_OUTPUTS, settings=amm)
    law = lqg_controller(G, tuple(c["lqg_measured"]), c["sample_time"],
                         weights=dict(c["lqg_weights"]), torque_weight=c["lqg_torque_weight"],
                         process_noise=c["lqg_process_noise"],
                         measurement_noise=dict(c["lqg_measurement_noise"]))
    return G, law


def _two_dof_drive(G, law, c, p, limit) -> Feedback:
    ctl = TwoDofLQG(G, law, tuple(c["lqg_measured"]), BangBang(), p, limit)
    return Feedback(ctl, outputs=ctl.outputs, sample_time=ctl.sample_time)


def loop_analysis(G, law, measured, f1: float, n_freq: int = 2000) -> dict:
    """The LQG's loop broken at the plant input, on the plant G (continuous, from linearize).

    L(z) = −C(z) G_d(z), G_d the zero-order-hold plant, C the compensator (law.system, from
    the measurements to the torque, its minus sign included): the return ratio seen at the
    torque. Closed loop (1 + L)⁻¹: its poles s = ln z / T; ``zeta1`` the smallest damping
    ratio among those between 0.5 f1 and 2 f1 (f1 the plant's first flexible frequency): the
    first flexible mode and the predictor's poles near it. Margins from python-control's
    frequency response of L on n_freq log-spaced points, 0.1 rad/s to the Nyquist frequency
    (its ``stability_margins`` goes through the transfer-function polynomials, which overflow
    on the 68-state ANCF plant): ``gm_db`` the gain margin [dB] closest to 0 dB among the
    phase crossovers (a negative one is a gain reduction margin: the rigid mode's phase sits
    near −180° at low frequency), ``pm`` the phase margin [deg] smallest in size among the
    gain crossovers, both interpolated linearly between grid points; ``s_max`` max|S| =
    max|1/(1 + L)| on the grid (1/max|S| is the distance of L from −1; it guarantees
    GM ≥ 20 log10(s/(s−1)) dB and PM ≥ 2 asin(1/(2s))).
    """
    import control as ct

    T = law.sample_time
    labels = list(G.output_labels)
    Gd = ct.c2d(G[[labels.index(n) for n in measured], 0], T, "zoh")
    L = -(law.system * Gd)
    z = np.asarray(ct.poles(ct.feedback(L, 1)), complex)
    s = np.log(z) / T
    f = np.abs(s) / (2 * np.pi)
    zeta = -s.real / np.maximum(np.abs(s), 1e-300)
    near = (f > 0.5 * f1) & (f < 2.0 * f1) & (s.imag > 0)
    w = np.logspace(-1, np.log10(0.999 * np.pi / T), n_freq)
    h = np.asarray(ct.frequency_response(L, w).complex).ravel()
    # phase crossovers: Im L changes sign where Re L < 0
    gms, pms = [], []
    for k in np.nonzero(np.sign(h.imag[:-1]) != np.sign(h.imag[1:]))[0]:
        a = h.imag[k] / (h.imag[k] - h.imag[k + 1])
        x = h[k] + a * (h[k + 1] - h[k])
        if x.real < 0:
            gms.append((-20 * np.log10(abs(x.real)), w[k] + a * (w[k + 1] - w[k])))
    mag = np.abs(h)
    for k in np.nonzero(np.sign(mag[:-1] - 1) != np.sign(mag[1:] - 1))[0]:
        a = (mag[k] - 1) / (mag[k] - mag[k + 1])
        x = h[k] + a * (h[k + 1] - h[k])
        pms.append((float(np.degrees(np.angle(-x))), w[k] + a * (w[k + 1] - w[k])))
    gm = min(gms, key=lambda g: abs(g[0])) if gms else (np.inf, np.nan)
    pm = min(pms, key=lambda p: abs(p[0])) if pms else (np.inf, np.nan)
    sens = np.abs(1 / (1 + h))
    k = int(np.argmax(sens))
    return {"stable": bool(np.all(np.abs(z) < 1.0)),
            "zeta1": float(zeta[near].min()), "f_zeta1 [Hz]": float(f[near][np.argmin(zeta[near])]),
            "gm_db": float(gm[0]), "f_gm [Hz]": float(gm[1] / (2 * np.pi)),
            "pm": float(pm[0]), "f_pm [Hz]": float(pm[1] / (2 * np.pi)),
            "s_max": float(sens[k]), "f_s_max [Hz]": float(w[k] / (2 * np.pi)),
            "poles": s, "w": w, "L": h}


def settling_time(result, setpoint: float, band: float = 0.01) -> float:
    """First time [s] after which the hub angle stays within ±band·setpoint of the set-point."""
    outside = np.nonzero(np.abs(result.hub_angle - setpoint) > band * abs(setpoint))[0]
    if outside.size == 0:
        return 0.0
    return float(result.t[outside[-1] + 1]) if outside[-1] + 1 < len(result.t) else float("nan")


def _row(name, r, c, last=0.5):
    window = c["residual_window"]
    late = r.t >= r.t[-1] - last
    return {"input": name, "end time [s]": float(r.t[-1]),
            "final hub angle [rad]": float(r.hub_angle[-1]),
            f"max |θ − r|, last {last:g} s [rad]":
                float(np.max(np.abs(r.hub_angle[late] - c["setpoint"]))),
            "hub settled to 1 % at [s]": settling_time(r, c["setpoint"]),
            "peak |tip deflection| [mm]": 1e3 * float(np.max(np.abs(r.tip_deflection))),
            "peak |torque| [N m]": float(np.max(np.abs(r.extra.get("applied_torque",
                                                                 r.hub_torque)))),
            f"residual RMS tip {window[0]:g}-{window[1]:g} s [mm]": 1e3 * residual_rms(r, window)}


def report(study, run, out: Path, coarse: bool = False) -> list[str]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    d = study.definition
    c = {**d["control"], **(d.get("coarse", {}).get("control", {}) if coarse else {})}
    p = LinkParams.from_preset(d.get("preset", "paper_table1"))
    payloads = [float(m) for m in c["payloads"]]
    written = []

    # 1. linear plants: Bode, pole-zero, RHP zero
    report_step("linear plants of " + ", ".join(MODELS))
    plants = _plants(study, coarse, payloads)
    written += _bode(plants, payloads, c["bode_range"], out, c.get("bode_points", 1500))
    report_step("figure pole_zero, plants.csv")
    name, pz = _pole_zero(plants, payloads, out)
    written.append(name)
    write_csv(pz, out / "plants.csv", index=False)

    # the shapers of the TOML against a fresh design (for 0 kg on the AMM's two modes)
    report_step("the shapers of the TOML against a fresh design")
    freqs = natural_frequencies("amm", p, 2, _settings(study, "amm", coarse) or None)
    design_ok = {}
    for group, method in (("zv", "ZV"), ("zvd", "ZVD")):
        fresh = shape_input(BangBang(), frequencies=freqs,
                            damping_ratios=[p.damping_ratio] * 2, method=method)
        group_def = next(g for g in d["groups"] if g["name"] == group)
        stored = drive_from_dict(group_def["drive"])
        design_ok[method] = (len(stored.times) == len(fresh.times)
                             and np.allclose(stored.times, fresh.times, rtol=1e-9, atol=1e-12)
                             and np.allclose(stored.amplitudes, fresh.amplitudes, rtol=1e-9))

    # 2. on the nonlinear ANCF model at 0 kg: the three torque cases and the two loops
    ancf_settings = _settings(study, "ancf", coarse)
    torque_runs = {}
    for group in SHAPERS:
        hits = [(case, r) for case, r in run.select(group=group, model="ancf")
                if dict(case.tags).get("payload_mass") == 0.0]
        if hits:
            torque_runs[group] = hits[0][1]
    t_fb = float(c["feedback_t_end"])
    report_step("PD on the ANCF model")
    pd_run = simulate("ancf", p, _pd_drive(c), t_fb, ancf_settings or None)
    record_result_timing("feedback: PD", pd_run)
    report_step("step LQG on the ANCF model")
    lqr_drive, law = _lqr_drive(p, c, _settings(study, "amm", coarse))
    lqr_run = simulate("ancf", p, lqr_drive, t_fb, ancf_settings or None)
    record_result_timing("feedback: step LQG", lqr_run)
    rows = [_row(SHAPERS[g], r, c) for g, r in torque_runs.items()]
    rows.append(_row(f"PD on the hub angle (kp {c['pd_gains'][0]:g}, kd {c['pd_gains'][1]:g})",
                     pd_run, c))
    rows.append(_row("step LQG (hub angle, tip deflection)", lqr_run, c))
    # the two-degree-of-freedom LQG: the bang-bang with feedback on the encoder and the gauge
    G_design, design = _lqg_design(p, c, _settings(study, "amm", coarse))
    limits = (float(c["lqg_saturation"]), float(c["lqg_paper_saturation"]))
    dof_runs = {}
    for limit in limits:
        report_step(f"2-DOF LQG on the ANCF model, ±{limit:g} N m")
        dof_runs[limit] = simulate("ancf", p, _two_dof_drive(G_design, design, c, p, limit),
                                   t_fb, ancf_settings or None)
        record_result_timing(f"feedback: 2-DOF LQG ±{limit:g} N m", dof_runs[limit])
        rows.append(_row(f"2-DOF LQG (bang-bang + hub angle, root strain), ±{limit:g} N m",
                         dof_runs[limit], c))
    comparison = pd.DataFrame(rows)
    write_csv(comparison, out / "comparison.csv", index=False)
    base = comparison["residual RMS tip %g-%g s [mm]" % tuple(c["residual_window"])].iloc[0]
    comparison["residual / bang-bang [-]"] = comparison[
        "residual RMS tip %g-%g s [mm]" % tuple(c["residual_window"])] / base
    write_csv(comparison, out / "comparison.csv", index=False)

    report_step("figure inputs_on_ancf")
    fig, axes = new_figure(3, 1, figsize=(8, 8), sharex=True)
    data = {}
    named = ([(SHAPERS[g], r) for g, r in torque_runs.items()] + [("PD", pd_run),
             ("step-LQG", lqr_run)]
             + [(f"2-DOF-LQG ±{limit:g} N m", dof_runs[limit]) for limit in limits])
    for label, r in named:
        u = r.extra.get("applied_torque", r.hub_torque)
        axes[0].plot(r.t, r.hub_angle, label=label)
        axes[1].plot(r.t, 1e3 * r.tip_deflection, label=label)
        axes[2].plot(r.t, u, label=label)
        # one column set per run (the two 2-DOF runs differ in their limit: "2-DOF-LQG_0.5Nm")
        key = label.replace("-shaped", "").replace(" ±", "_").replace(" ", "")
        data.update({f"t_{key}": r.t, f"hub_angle_{key}": r.hub_angle,
                     f"tip_deflection_{key}": r.tip_deflection, f"torque_{key}": u})
    axes[0].axhline(c["setpoint"], color="0.5", lw=0.8, ls=":")
    axes[0].set(ylabel="hub angle θ [rad]", title="nonlinear ANCF model, payload 0 kg")
    axes[1].set(ylabel="tip deflection [mm]")
    axes[2].set(ylabel="motor torque [N m]", xlabel="time t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[2].set_ylim(-1.2, 1.2)
    written.append(_save(fig, out, "inputs_on_ancf", data, left=0.9, hspace=0.3))

    # 2b. the two-degree-of-freedom LQG's loop on the three plants and the mismatched ones
    measured = tuple(c["lqg_measured"])
    loop_plants = {"amm (design)": G_design}
    for model in ("cms", "ancf"):
        loop_plants[model] = linearize(model, p, outputs=LOOP_OUTPUTS,
                                       settings=_settings(study, model, coarse) or None)
    for key, values in c.get("robustness", {}).items():
        for value in values:
            loop_plants[f"ancf, {key} {value:g}"] = linearize(
                "ancf", p.replace(**{key: float(value)}), outputs=LOOP_OUTPUTS,
                settings=ancf_settings or None)
    loops, margin_rows = {}, []
    import control as ct
    for name, G in loop_plants.items():
        poles = np.asarray(ct.poles(G))
        f1 = float(np.sort(np.abs(poles[np.abs(poles) > 1e-2]))[0] / (2 * np.pi))
        a = loops[name] = loop_analysis(G, design, measured, f1)
        open_zeta = -poles.real / np.maximum(np.abs(poles), 1e-300)
        first = np.argmin(np.abs(np.abs(poles) - 2 * np.pi * f1))
        margin_rows.append({"plant": name, "f1 [Hz]": f1,
                            "open-loop ζ1 [-]": float(open_zeta[first]),
                            "closed loop stable": a["stable"],
                            "closed-loop ζ1 [-]": a["zeta1"], "ζ1 at [Hz]": a["f_zeta1 [Hz]"],
                            "gain margin [dB]": a["gm_db"], "GM at [Hz]": a["f_gm [Hz]"],
                            "phase margin [deg]": a["pm"], "PM at [Hz]": a["f_pm [Hz]"],
                            "max|S| [-]": a["s_max"], "max|S| at [Hz]": a["f_s_max [Hz]"]})
    margins = pd.DataFrame(margin_rows)
    write_csv(margins, out / "margins.csv", index=False)
    fig, axes = new_figure(1, 2, figsize=(11, 4.2))
    data = {}
    for name, a in loops.items():
        kind = name.split(" ")[0].rstrip(",")
        st = style(kind) if kind in MODELS else {}
        kw = dict(color=st.get("color"), lw=1.2) if "," not in name else dict(lw=0.8, ls="--")
        axes[0].loglog(a["w"] / (2 * np.pi), np.abs(1 / (1 + a["L"])), label=name, **kw)
        near = a["poles"][(np.abs(a["poles"]) < 2 * np.pi * 60) & (a["poles"].imag >= 0)]
        axes[1].plot(near.real, near.imag / (2 * np.pi), "x" if "," not in name else ".",
                     color=kw.get("color"), label=name)
        data[f"f_Hz_{name}"] = a["w"] / (2 * np.pi)
        data[f"S_abs_{name}"] = np.abs(1 / (1 + a["L"]))
        data[f"cl_pole_re_{name}"] = near.real
        data[f"cl_pole_im_Hz_{name}"] = near.imag / (2 * np.pi)
    axes[0].axhline(2.0, color="0.5", lw=0.8, ls=":")
    axes[0].set(xlabel="frequency f [Hz]", ylabel="|S| = |1/(1 + L)| [-]",
                title="sensitivity at the plant input (2-DOF LQG)")
    zeta_lines = np.linspace(0, 2 * np.pi * 60, 2)
    for zl in (0.1, 0.2):
        axes[1].plot(-zl / np.sqrt(1 - zl * zl) * zeta_lines, zeta_lines / (2 * np.pi),
                     color="0.6", lw=0.7, ls=":")
    axes[1].set(xlabel="Re s [1/s]", ylabel="Im s / 2π [Hz]",
                title="closed-loop poles below 60 Hz (dotted: ζ = 0.1, 0.2)")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    written.append(_save(fig, out, "lqg_loop", data, wspace=0.9))

    # 3. robustness: residual against payload, shapers designed for 0 kg
    report_step("figure shaper_robustness, CONTROL.md")
    rob = []
    for group in SHAPERS:
        for model in MODELS:
            for case, r in run.select(group=group, model=model):
                rob.append({"input": SHAPERS[group], "model": model,
                            "payload [kg]": float(dict(case.tags)["payload_mass"]),
                            "residual RMS [mm]": 1e3 * residual_rms(r, c["residual_window"]),
                            "success": bool(r.success)})
    rob = pd.DataFrame(rob).sort_values(["model", "input", "payload [kg]"])
    plain = rob[rob["input"] == "bang-bang"].set_index(["model", "payload [kg]"])[
        "residual RMS [mm]"]
    rob["residual / bang-bang [-]"] = [
        row["residual RMS [mm]"] / plain.get((row["model"], row["payload [kg]"]), np.nan)
        for _, row in rob.iterrows()]
    fig, axes = new_figure(1, 2, figsize=(10, 4))
    for model in sorted(set(rob["model"])):
        for group, marker in zip(SHAPERS, ("o", "s", "^")):
            sel = rob[(rob["model"] == model) & (rob["input"] == SHAPERS[group])]
            st = style(model)
            kw = dict(color=st["color"], linestyle=st["linestyle"], marker=marker,
                      label=f"{model}, {SHAPERS[group]}")
            axes[0].semilogy(sel["payload [kg]"], sel["residual RMS [mm]"], **kw)
            if group != "bang_bang":
                axes[1].semilogy(sel["payload [kg]"], sel["residual / bang-bang [-]"], **kw)
    axes[0].set(xlabel="payload mass [kg]", ylabel="residual RMS tip deflection [mm]",
                title="residual vibration (shapers designed for 0 kg)")
    axes[1].set(xlabel="payload mass [kg]", ylabel="shaped / bang-bang [-]",
                title="relative to the bang-bang at the same payload")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    written.append(_save(fig, out, "shaper_robustness", rob, wspace=0.9))
    write_csv(rob, out / "robustness.csv", index=False)

    # 4. CONTROL.md
    zvd_drive = drive_from_dict(next(g for g in d["groups"] if g["name"] == "zvd")["drive"])
    zvd_end = zvd_drive.base.t_off + zvd_drive.times[-1]
    window = c["residual_window"]
    rhp = pz.pivot(index="model", columns="payload [kg]", values="RHP zero, endpoint [rad/s]")
    rhp.columns = [f"{m:g} kg" for m in rhp.columns]
    # in a fixed order (the runner's is the order the cases finished in)
    failures = [f"- {case.label()}: {msg}"
                for case, msg in sorted(run.failures, key=lambda f: f[0].label())]
    K, L = law.gains
    lines = [
        "# Control study: linear plants, input shaping, PD and LQG",
        "",
        f"Written by `flm-study run control{' --coarse' if coarse else ''}`"
        f"{' (coarse CI settings)' if coarse else ''}. Table I link (`paper_table1`), "
        f"structural damping ratio {p.damping_ratio:g}. "
        f"{len(run.cases)} torque cases run by the study runner (which of them came from its "
        f"cache: `timings_control.csv`); the {2 + len(dof_runs)} Feedback runs (PD, step "
        f"LQG, and the two-degree-of-freedom LQG at {len(dof_runs)} torque limits) are not "
        "study cases: a Feedback drive holds code, so "
        "the runner refuses it (not rebuildable from `to_dict()`) and this script runs them "
        "with `flm_exu.simulate` (uncached).",
        "",
        "## What it shows",
        "",
        *_findings(pz, comparison, rob, margins, c),
        "",
        "## Linear plants",
        "",
        "`linearize(model, p, outputs=(\"hub_angle\", \"endpoint\"))` about rest, for each model "
        f"and the paper's payloads ({', '.join(f'{m:g}' for m in payloads)} kg). The AMM plant "
        "includes the centrifugal stiffening term's linearisation (`geometric_stiffening`), "
        "which is zero about rest; friction is not in any plant.",
        "",
        "![Bode hub](bode_hub_angle.png)",
        "",
        "![Bode endpoint](bode_endpoint.png)",
        "",
        "![pole-zero](pole_zero.png)",
        "",
        "Each plant: first two flexible frequencies, poles at s = 0 (a free hub: 2), the "
        "endpoint channel's real right-half-plane zero (non-minimum phase, Cannon & Schmitz "
        "1984) and the largest real part of the hub-angle channel's zeros (< 0: minimum "
        "phase, collocated):",
        "",
        markdown_table(pz),
        "",
        "The endpoint's RHP zero [rad/s] by model and payload:",
        "",
        markdown_table(rhp, index=True),
        "",
        "## Bang-bang, shaped inputs, PD and LQG on the nonlinear ANCF model",
        "",
        f"Shapers: `shape_input(BangBang(), frequencies=natural_frequencies(\"amm\", p, 2), "
        f"damping_ratios=[{p.damping_ratio:g}] * 2, method=...)`, designed for 0 kg on the "
        f"AMM's {freqs[0]:.4f} and {freqs[1]:.4f} Hz. Their impulses are written out in "
        "`studies/control.toml` (so that the cases are data); designed again now they "
        + ("agree" if all(design_ok.values()) else
           "DO NOT agree (" + ", ".join(k for k, v in design_ok.items() if not v)
           + "): update the TOML") + ".",
        f"PD: u = {c['pd_gains'][0]:g} (r − θ) − {c['pd_gains'][1]:g} θ̇, r = "
        f"{c['setpoint']:g} rad (the rigid bang-bang's final angle), sampled every "
        f"{c['sample_time'] * 1e3:g} ms (zero-order hold).",
        "Step LQG: `lqg_controller` on the AMM plant (hub angle, tip deflection, endpoint), "
        f"weights {dict(c['lqr_weights'])}, torque weight {c['lqr_torque_weight']:g}, "
        f"torque limited to ±{c.get('lqr_saturation')} N m (the predictor goes on with the "
        "unsaturated law: no anti-windup); the "
        "modal states come from a stationary Kalman predictor on the measured hub angle and "
        f"tip deflection (K has {K.shape[1]} states), same set-point and sampling. Designed on "
        "the linear AMM, run on the nonlinear ANCF model. Its residual window holds the end "
        "of its own settling (it has no end of manoeuvre).",
        f"2-DOF LQG: u = bang-bang(t) − K (x̂ − x_r(t)), clipped to the motor's limit (±"
        f"{limits[0]:g} N m assumed, and the paper's ±{limits[1]:g} N m in a second run); "
        "x_r the bang-bang's rigid-body motion (θ_r, θ̇_r, flexible states 0), K and the "
        "stationary Kalman predictor x̂ from `lqg_controller` on the AMM plant with "
        f"{int(c['lqg_n_modes'])} modes (a root strain from few hub modes is approximate: its "
        "quasi-static part is 5.5 % low with 4 modes and 46 % with 2, which the predictor "
        "takes as model error; VALIDATION.md's converged strain needs 8 or more), measuring "
        "what a rig has: the hub encoder and a root "
        f"strain gauge ({', '.join(c['lqg_measured'])}; noise variances "
        f"{dict(c['lqg_measurement_noise'])}), weights {dict(c['lqg_weights'])}, torque weight "
        f"{c['lqg_torque_weight']:g}, process noise {c['lqg_process_noise']:g} (N m)²; the "
        "predictor is fed the torque applied after the limit (no windup). Without the "
        "feedforward it is the LQG, so its loop broken at the plant input is the LQG's "
        "(next section). The same manoeuvre as the bang-bang: the feedback adds damping.",
        f"Residual vibration: RMS of the tip deflection over {window[0]:g}-{window[1]:g} s "
        "(after every input has ended: the ZVD-shaped bang-bang ends at "
        f"{zvd_end:.3f} s).",
        "",
        "![inputs](inputs_on_ancf.png)",
        "",
        markdown_table(comparison),
        "",
        "## The 2-DOF LQG's loop: damping and margins on the three plants",
        "",
        "The loop broken at the plant input, L(z) = −C(z) G_d(z) (C the LQG compensator from "
        "the measurements to the torque, G_d the zero-order-hold plant at "
        f"{c['sample_time'] * 1e3:g} ms), with python-control: the design plant (AMM, "
        f"{int(c['lqg_n_modes'])} modes), the CMS and ANCF plants (`linearize`, the study's "
        "settings), and the ANCF plant of links the design does not know (length ±20 %, a "
        "payload). Closed-loop ζ₁: the smallest damping ratio of the closed-loop poles between "
        "0.5 f₁ and 2 f₁ (the first flexible mode and the predictor's poles near it). Gain "
        "margin: the one closest to 0 dB (the rigid mode makes the loop conditionally stable "
        "at low frequency); max|S| = max|1/(1 + L)| bounds both (max|S| ≤ 2: GM ≥ 6 dB, "
        "PM ≥ 29°).",
        "",
        "![loop](lqg_loop.png)",
        "",
        markdown_table(margins),
        "",
        "## Shaper robustness to the payload",
        "",
        "The shapers stay those designed for 0 kg while the payload grows (the AMM with "
        "geometric stiffening, and the ANCF model). Residual as above:",
        "",
        "![robustness](shaper_robustness.png)",
        "",
        markdown_table(_robustness_table(rob)),
        "",
        "Data: `plants.csv`, `comparison.csv`, `margins.csv`, `robustness.csv` and one CSV "
        "per figure.",
        "",
        "## Runs",
        "",
        f"Torque cases: {len(run.cases)} ({run.distinct} distinct runs), "
        f"{len(run.failures)} failed. Run times (the cases, the Feedback runs: PD, step LQG "
        "and 2-DOF LQG, the linear plants) are in `timings_control.csv` (not tracked: they "
        "change from run to run).",
    ]
    if failures:
        lines += ["", "Failed cases:", ""] + failures
    # runs the study keeps beyond the AMM's default form bound ([checks]: 10.0)
    beyond = sorted((case.label(), float(result.stats["form_error"]))
                    for case in run.cases if case.model == "amm"
                    for result in [run.result(case)]
                    if result is not None and result.stats.get("form_error") is not None
                    and result.stats["form_error"] > 0.1)
    if beyond:
        lines += ["", "Kept beyond the AMM's default model-form bound (0.1 of the tip's peak; "
                  "`[checks]` in `studies/control.toml`): the estimated error of its "
                  "equations, linear in the deformation, against the geometrically exact "
                  "ANCF; their tip histories and residual vibration are the AMM's, not the "
                  "link's:", ""] + [f"- {label}: {error:.3f}" for label, error in beyond]
    lines += [""]
    write_text(out / "CONTROL.md", "\n".join(lines))
    written.append("CONTROL.md")
    return written
