"""Report of the validation study: reports/VALIDATION.md.

Called by the runner as ``report(study, run, out_dir, coarse)`` with the finished cases (the
damped bang-bang rest-angle runs, Kane-Ryan-Banerjee's and Simo-Vu-Quoc's spin-ups, the
time-step series). Computed here, as they are not time simulations: the frequency tables
(:func:`flm_exu.natural_frequencies` against :func:`flm_exu.models.beam_modes.solve_modes`), an
independent Euler-Bernoulli Hermite FE of the link (:func:`_fe_model`, written here and
sharing nothing with the package's models), Exudyn's static cantilever
(:func:`flm_exu.models.ancf.static_tip_displacement`), the mesh and mode convergence orders and the
linear plants (:func:`flm_exu.linearize`). Every row holds source, quantity, reference value,
the model's value, its error, the bound and why that bound; ``validation.csv`` holds them all.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import pandas as pd
import scipy.linalg as sl
from scipy.optimize import brentq, least_squares

from flm_exu import MODELS, LinkParams, SpinUp, linearize, natural_frequencies
from flm_exu.models.ancf import static_tip_displacement
from flm_exu.models.beam_modes import BeamProblem, solve_modes
from flm_exu.figures import fixed_layout, new_figure, save_figure, style
from flm_exu.models.registry import get_model
from flm_exu.study import (markdown_table, record_timing, report_step, write_csv,
                           write_text)

#: models the report needs among the run's (``flm-study run validation --models`` must include
#: them, checked before any case runs): its tables index the ANCF spin-up runs and the AMM's
#: series (a subset without either ended the report in a KeyError)
REPORT_MODELS = ("amm", "ancf")
#: the reference values the project quotes (and its tests hold the models to), rounded roots
#: of the frequency equation: held against the roots themselves
QUOTED = "docs/design.md, reference values (frequency-equation roots to 1 mHz)"
#: Blevins, Formulas for Natural Frequency and Mode Shape (1979), Table 8-1, uniform beams:
#: the eigenvalues λᵢ = βᵢL of the two limits of the hub (J_h → ∞: clamped-free; J_h = 0:
#: pinned-free, tan λ = tanh λ), to the 9 digits printed there
BLEVINS = "Blevins (1979), Formulas for Natural Frequency and Mode Shape, Table 8-1"
BLEVINS_LAMBDA = {"clamped": (1.87510407, 4.69409113, 7.85475744),
                  "pinned": (3.92660231, 7.06858275, 10.21017612)}
FREQ_EQ = "frequency equation (flm_exu.models.beam_modes.solve_modes)"
FE_SRC = "independent Euler-Bernoulli Hermite FE (studies/validation.py)"
SECTIONS = ("## 1. Natural frequencies", "## 2. Independent FE check",
            "## 3. Rigid-body rest angle", "## 4. Exudyn's large-deflection cantilever",
            "## 5. Kane, Ryan & Banerjee", "## 6. Simo & Vu-Quoc",
            "## 7. Convergence orders", "## 8. Linear plants", "## 9. Energy balance")
SPIN_UP = {
    "kane": ("Kane, Ryan & Banerjee (1987), J. Guid. Control Dyn. 10(2)",
             "L = 8 m, E = 6.8952e10 Pa, ρ = 2766.67 kg/m³, A = 7.2968e-5 m², "
             "I = 8.2189e-9 m⁴"),
    "simo": ("Simo & Vu-Quoc (1986), J. Appl. Mech. 53",
             "L = 10 m, EA = 2.8e7 N, EI = 1.4e4 N m², ρA = 1.2 kg/m (here E = 7e10 Pa, "
             "ρ = 3000 kg/m³, A = 4e-4 m², I = 2e-7 m⁴: the rectangle t = 77.46 mm in the "
             "plane of motion, w = 5.164 mm)"),
}



def _failure_order(failure) -> str:
    """The failed cases in a fixed order (the runner's is the order they finished in)."""
    return failure[0].label()

def _save(fig, out: Path, name: str, data, **layout) -> str:
    """Write the figure as PNG and PDF and its data as CSV; returns the name."""
    frame = data if isinstance(data, pd.DataFrame) else pd.DataFrame(
        {k: pd.Series(np.asarray(v)) for k, v in data.items()})
    fixed_layout(fig, **layout)
    save_figure(fig, out / name)
    write_csv(frame, out / f"{name}.csv", index=False)
    return name


def _plain_log(ax, axes="y") -> None:
    """Decade labels as plain text (1e-08), no minor labels: matplotlib's default mathtext
    labels on log axes cost ~1 s a figure here (measured: 10 of the report's 17 s)."""
    from matplotlib.ticker import LogFormatter, NullFormatter

    for name in axes:
        axis = getattr(ax, f"{name}axis")
        axis.set_major_formatter(LogFormatter(labelOnlyBase=True))
        axis.set_minor_formatter(NullFormatter())


def _config(study, coarse: bool) -> dict:
    d = study.definition
    return {**d["validation"], **(d.get("coarse", {}).get("validation", {}) if coarse else {})}


def _row(section, source, quantity, reference, model, value, error, bound, why):
    return {"section": section, "source": source, "quantity": quantity,
            "reference": reference, "model": model, "value": value, "error": error,
            "bound": bound, "within": bool(abs(error) <= bound), "why this bound": why}


def _beta_h(problem_params: LinkParams, f_hz: float, n_elements: int) -> float:
    """β h of a mode of frequency f [Hz] on an n-element mesh: β⁴ = ω² ρA / EI."""
    p = problem_params
    beta = (2 * np.pi * f_hz) ** 0.5 * (p.mass_per_length / p.bending_stiffness) ** 0.25
    return float(beta * p.length / n_elements)


def _frequency_cases(c):
    """(name, params, BeamProblem) of every frequency case (section 1 and 2)."""
    p0 = LinkParams.from_preset("paper_table1")
    full = LinkParams.from_preset("paper_table1_full").replace(friction_torque=0.0)
    j_big = float(c["clamped_limit_hub_inertia"])
    cases = [("Table I hub", p0, BeamProblem.from_params(p0)),
             ("clamped-free limit (J_h = %g kg m²)" % j_big, p0.replace(hub_inertia=j_big),
              BeamProblem.from_params(p0, root="clamped")),
             ("pinned-free limit (J_h = 0)", p0.replace(hub_inertia=0.0),
              BeamProblem.from_params(p0.replace(hub_inertia=0.0)))]
    for m in c["payloads"]:
        p = p0.replace(payload_mass=float(m))
        cases.append((f"payload {m:g} kg", p, BeamProblem.from_params(p)))
    cases.append(("joint spring (paper_table1_full, no friction)", full,
                  BeamProblem.from_params(full)))
    return cases


def _model_bound(model, p, f_ref, c, settings, limit=0.0):
    """The relative bound on a model's frequency and why (section 1; reused in 2 and 8)."""
    if model == "amm":
        bound, why = 1e-8, ("the AMM's basis is the exact modes of the same frequency "
                            "equation: round-off only")
    elif model == "ancf":
        n_el = get_model("ancf").make_settings(settings or {}).n_elements
        bh = _beta_h(p, f_ref, n_el)
        bound = bh**4 / 720
        why = (f"{n_el} Hermite-cubic elements: eigenvalue error O((βh)^4) (Strang & Fix "
               f"1973, ch. 6); bound (βh)^4/720 with βh = {bh:.3g} (the measured errors are "
               "0.4 of it; the order itself in section 7)")
    else:
        bound = float(c["cms_frequency_bound"])
        why = ("empirical: the solid mesh" + (f" (coarse: mesh_size {settings['mesh_size']} m)"
                                              if settings else " (default mesh)")
               + ", the solid's Poisson and shear effects and the Craig-Bampton truncation; "
               "no a-priori estimate is implemented (section 7: mesh observed only)")
    if limit:
        why += (f"; + {limit:.2g} for the finite hub inertia (the link's inertia about the "
                "pivot over J_h)")
    return bound + limit, why


# ----------------------------------------------------------------------------- frequencies
def _quoted_rows(c):
    """The frequency equation against a textbook (Blevins' eigenvalues of its two limits) and
    the project's quoted reference values against the equation's roots."""
    p0 = LinkParams.from_preset("paper_table1")
    rows = []
    for root, problem in (("clamped", BeamProblem.from_params(p0, root="clamped")),
                          ("pinned", BeamProblem.from_params(p0.replace(hub_inertia=0.0)))):
        lam = solve_modes(problem, len(BLEVINS_LAMBDA[root])).beta * p0.length
        name = "clamped-free" if root == "clamped" else "pinned-free (J_h = 0)"
        for k, ref in enumerate(BLEVINS_LAMBDA[root]):
            rows.append(_row("quoted", BLEVINS, f"{name}: λ{k + 1} = β{k + 1}L [-]", float(ref),
                             "frequency equation", float(lam[k]), float(lam[k] - ref), 5e-9,
                             "Blevins prints λ to 8 decimals: a correctly rounded value is "
                             "within half a unit in its last digit, 5e-9 absolute, of the "
                             "root (flm_exu.models.beam_modes solves the equation to ~1e-12)"))
    decimals = int(c["quoted_decimals"])
    half = 0.5 * 10.0 ** -decimals
    for name, problem, quoted in (
            ("Table I hub", BeamProblem.from_params(p0), c["table1_hub_hz"]),
            ("clamped-free (clamped root)", BeamProblem.from_params(p0, root="clamped"),
             c["clamped_free_hz"])):
        exact = solve_modes(problem, len(quoted)).frequency_hz
        for k, q in enumerate(quoted):
            why = (f"quoted to {decimals} decimals (1 mHz): a correctly rounded value is "
                   f"within half a unit in its last digit, {half:g} Hz absolute "
                   f"({half / q:.2g} relative), of the root")
            rows.append(_row("quoted", QUOTED, f"{name}: f{k + 1} [Hz]", float(q),
                             "frequency equation", float(exact[k]), float(exact[k] - q),
                             half, why))
    return rows


def _frequencies(c, cases):
    """Each model's first n frequencies against the frequency equation's roots."""
    n = int(c["frequency_modes"])
    cms_settings = c.get("cms_frequency_settings") or None
    rows, fig_rows, computed = [], [], {}
    for name, p, problem in cases:
        modes = solve_modes(problem, n)
        exact = modes.frequency_hz
        clamped = "clamped" in name
        limit = p.mass_per_length * p.length**3 / (3 * p.hub_inertia) if clamped else 0.0
        for model in MODELS:
            settings = cms_settings if model == "cms" else None
            report_step(f"frequencies: {name}, {model}")
            f = natural_frequencies(model, p, n, settings)
            computed[(name, model)] = f
            for k in range(n):
                rel = float(f[k] / exact[k] - 1)
                bound, why = _model_bound(model, p, exact[k], c, settings, limit)
                rows.append(_row("frequencies", FREQ_EQ, f"{name}: f{k + 1} [Hz]",
                                 float(exact[k]), model, float(f[k]), rel, bound, why))
                fig_rows.append({"case": name, "mode": k + 1, "model": model,
                                 "relative error": rel})
    return rows, pd.DataFrame(fig_rows), computed


#: where the frequency figures draw an error that is exactly 0 (log axis)
ZERO_FLOOR = 1e-17


def _frequency_figure(frame, out, name, title, ylabel):
    """|relative error| of every model's frequencies, grouped by case, one column of points
    per mode (f1 … f4 labelled under the axis, the case below them); an error that is exactly
    0 (round-off cancelled) is drawn as an open triangle at :data:`ZERO_FLOOR`."""
    fig, ax = new_figure(1, 1, figsize=(9, 3.6))
    cases = list(dict.fromkeys(frame["case"]))
    models = list(dict.fromkeys(frame["model"]))
    modes = sorted(set(frame["mode"]))
    spacing = 0.8 / len(modes)

    def column(case, mode):
        return cases.index(case) + spacing * (mode - (len(modes) + 1) / 2)

    zeros_drawn = False
    for j, model in enumerate(models):
        sel = frame[frame["model"] == model]
        x = np.array([column(cs, m) for cs, m in zip(sel["case"], sel["mode"])])
        x = x + 0.35 * spacing * (j - (len(models) - 1) / 2) / max(len(models) - 1, 1)
        err = np.abs(np.asarray(sel["relative error"], float))
        st = style(model) if model in MODELS else {"color": "k", "label": model}
        zero = err == 0.0
        ax.semilogy(x[~zero], err[~zero], "o", color=st["color"], markersize=5,
                    label=st.get("label", model))
        if zero.any():
            ax.semilogy(x[zero], np.full(zero.sum(), ZERO_FLOOR), "v", color=st["color"],
                        markerfacecolor="none", markersize=5)
            zeros_drawn = True
    if zeros_drawn:
        ax.semilogy([], [], "v", color="0.3", markerfacecolor="none",
                    label=f"exactly 0 (drawn at {ZERO_FLOOR:g})")
    positions = [column(cs, m) for cs in cases for m in modes]
    ax.set_xticks(positions, [f"f{m}" for _ in cases for m in modes], fontsize=6)
    ax.set_xticks(range(len(cases)), [cs.split(" (")[0] for cs in cases], minor=True,
                  fontsize=8)
    ax.tick_params(axis="x", which="minor", length=0, pad=13)
    ax.tick_params(axis="x", which="major", length=2, pad=2)
    ax.set_xlim(-0.5, len(cases) - 0.5)
    for k in range(1, len(cases)):
        ax.axvline(k - 0.5, color="0.85", linewidth=0.8)
    ax.set_ylabel(ylabel)
    ax.set_title(title, pad=18)
    _plain_log(ax)
    nonzero = np.abs(np.asarray(frame["relative error"], float))
    nonzero = nonzero[nonzero > 0]
    low = ZERO_FLOOR if zeros_drawn else 10.0 ** np.floor(np.log10(nonzero.min()))
    ax.set_ylim(low / 3, 0.1)
    ax.grid(alpha=0.3, which="major", axis="y")
    # one row between the title and the axes: never over a point
    handles, labels = ax.get_legend_handles_labels()
    ax.legend(handles, labels, fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0),
              ncol=len(labels), frameon=False, handletextpad=0.3, columnspacing=1.2)
    return _save(fig, out, name, frame, left=0.8, right=0.1, bottom=0.5, top=0.55)


# ---------------------------------------------------------------------- independent FE
def _fe_model(p: LinkParams, n_elements: int):
    """Euler-Bernoulli Hermite-cubic FE of the link on its hub, independent of the package.

    Absolute transverse deflection w(x) with nodal (w, w'); the hub is the root node's slope
    θ = w'(0) with w(0) = 0 (a rigid clamp on a free pivot), inertia I_h (+ G² I_r for a rigid
    joint); a joint spring K_s adds the gearbox output angle φ (inertia G² I_r) and the energy
    K_s (φ − θ)²/2; the payload m_p, J_p sits on the tip node. Consistent mass (Przemieniecki
    1968, ch. 11).

    Returns
    -------
    K, M : ndarray
        Stiffness and mass on the free coordinates [SI].
    i_torque, i_tip : int
        Index of the coordinate the motor torque acts on (φ or θ) and of w(L).
    """
    L, EI, rA = p.length, p.bending_stiffness, p.mass_per_length
    h = L / n_elements
    ke = EI / h**3 * np.array([[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h],
                               [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]])
    me = rA * h / 420 * np.array([[156, 22 * h, 54, -13 * h],
                                  [22 * h, 4 * h * h, 13 * h, -3 * h * h],
                                  [54, 13 * h, 156, -22 * h],
                                  [-13 * h, -3 * h * h, -22 * h, 4 * h * h]])
    nd = 2 * (n_elements + 1)
    K, M = np.zeros((nd, nd)), np.zeros((nd, nd))
    for e in range(n_elements):
        K[2 * e:2 * e + 4, 2 * e:2 * e + 4] += ke
        M[2 * e:2 * e + 4, 2 * e:2 * e + 4] += me
    M[1, 1] += p.hub_inertia
    M[nd - 2, nd - 2] += p.payload_mass
    M[nd - 1, nd - 1] += p.payload_inertia
    K, M = K[1:, 1:], M[1:, 1:]                      # w(0) = 0; θ is now coordinate 0
    i_tip = nd - 3
    if p.joint_stiffness is None:
        M[0, 0] += p.reflected_rotor_inertia
        return K, M, 0, i_tip
    k = p.joint_stiffness
    K = np.pad(K, ((1, 0), (1, 0)))
    M = np.pad(M, ((1, 0), (1, 0)))
    M[0, 0] = p.reflected_rotor_inertia
    K[np.ix_([0, 1], [0, 1])] += k * np.array([[1.0, -1.0], [-1.0, 1.0]])
    return K, M, 0, i_tip + 1


def _fe_frequencies(p: LinkParams, n: int, n_elements: int) -> np.ndarray:
    """First n flexible frequencies [Hz] of the FE (the one rigid-body mode dropped).

    Shift-invert: the largest eigenvalues μ = 1/(λ + s) of (M, K + sM), s of the order of
    the first eigenvalue. ``eigh(K, M)`` directly leaves the low modes a relative round-off
    of ε λ_max/λ₁ (measured 7e-8 on f1 with 100 elements, above the discretisation error);
    shifted, it is ε (λ + s)²/(s λ), ~1e-14.
    """
    K, M, _, _ = _fe_model(p, n_elements)
    s = 100.0 * p.bending_stiffness / (p.mass_per_length * p.length**4)
    mu = sl.eigh(M, K + s * M, eigvals_only=True, subset_by_index=[len(K) - n - 1, len(K) - 1])
    lam = np.sort(1.0 / mu - s)
    return np.sqrt(lam[1:]) / (2 * np.pi)


def _fe_endpoint_zero(p: LinkParams, n_elements: int) -> float:
    """Real RHP zero σ [rad/s] of torque -> endpoint w(L) of the FE.

    The transmission zeros are the s where [[M s² + K, −b], [c, 0]] is singular, b the
    torque's coordinate and c = w(L): the eigenvalues of the pencil (K, M) with b's row and
    c's column removed (the link with its tip held still on the arc). A real pair ±σ has
    s² = σ² > 0, i.e. a negative eigenvalue −σ² (Cannon & Schmitz 1984).
    """
    K, M, i_u, i_y = _fe_model(p, n_elements)
    rows = np.delete(np.arange(len(K)), i_u)
    cols = np.delete(np.arange(len(K)), i_y)
    # inverted, μ = 1/λ (the pinned-tip pencil is regular at 0): the low eigenvalues come out
    # with a relative round-off of ε, not ε λ_max/λ (as for the frequencies)
    mu = sl.eig(M[np.ix_(rows, cols)], K[np.ix_(rows, cols)], right=False)
    mu = mu[np.isfinite(mu) & (np.abs(mu.imag) <= 1e-9 * np.abs(mu))].real
    return float(np.sqrt(-1.0 / mu[mu < 0].min()))


def _pencil_zero(M, K, b, c) -> float:
    """Real RHP zero σ [rad/s] of y = c·q, M q̈ + K q = b u, from the second-order pencil:
    det [[K − λM, −b], [cᵀ, 0]] = 0 with λ = −s² (no first-order state space)."""
    n = len(M)
    A = np.block([[K, -np.asarray(b, float)[:, None]], [np.asarray(c, float)[None, :],
                                                        np.zeros((1, 1))]])
    B = np.zeros((n + 1, n + 1))
    B[:n, :n] = M
    lam = sl.eig(A, B, right=False)
    lam = lam[np.isfinite(lam) & (np.abs(lam.imag) <= 1e-9 * np.abs(lam))].real
    return float(np.sqrt(-lam[lam < 0].max()))


def _fe_check(c, cases, computed):
    """Section 2: the frequency equation and every model against the independent FE."""
    n = int(c["frequency_modes"])
    n_fe = int(c["fe_elements"])
    cms_settings = c.get("cms_frequency_settings") or None
    rows, fig_rows = [], []
    for name, p, problem in cases:
        fe = _fe_frequencies(p, n, n_fe)
        exact = solve_modes(problem, n).frequency_hz
        clamped = "clamped" in name
        for k in range(n):
            bh = _beta_h(p, fe[k], n_fe)
            fe_bound = bh**4 / 720
            fe_why = (f"the FE's own error: {n_fe} Hermite cubics, (βh)^4/720 with βh = "
                      f"{bh:.3g} (as for the ANCF, Strang & Fix ch. 6)")
            # the limit case: the FE holds J_h = 1e4 itself, the frequency equation a clamp
            limit = p.mass_per_length * p.length**3 / (3 * p.hub_inertia) if clamped else 0.0
            rows.append(_row("frequencies FE", FE_SRC, f"{name}: f{k + 1} [Hz]", float(fe[k]),
                             "frequency equation", float(exact[k]), float(exact[k] / fe[k] - 1),
                             fe_bound + limit, fe_why + (f"; + {limit:.2g}: the equation's "
                                                         "clamp against the FE's finite J_h"
                                                         if limit else "")))
            fig_rows.append({"case": name, "mode": k + 1, "model": "frequency equation",
                             "relative error": float(exact[k] / fe[k] - 1)})
            for model in MODELS:
                f = computed[(name, model)]
                settings = cms_settings if model == "cms" else None
                bound, why = _model_bound(model, p, fe[k], c, settings)
                rel = float(f[k] / fe[k] - 1)
                rows.append(_row("frequencies FE", FE_SRC, f"{name}: f{k + 1} [Hz]",
                                 float(fe[k]), model, float(f[k]), rel, bound + fe_bound,
                                 why + "; + " + fe_why))
                fig_rows.append({"case": name, "mode": k + 1, "model": model,
                                 "relative error": rel})
    return rows, pd.DataFrame(fig_rows)


# ------------------------------------------------------------------------------ rest angle
def _rest_angle(run, c, out):
    rows, data = [], {}
    fig, ax = new_figure(1, 1, figsize=(8, 3.5))
    for case, r in run.select(group="rest_angle"):
        p = case.params
        i_total = p.hub_inertia + p.reflected_rotor_inertia + p.mass_per_length * p.length**3 / 3
        # the bang-bang's double integral over I_total (total angular momentum is zero after)
        drive = case.drive
        exact = drive.amplitude * (drive.t_switch - drive.t_on) ** 2 / i_total
        err = float(r.hub_angle[-1] - c["rigid_angle"])
        delta = float(np.max(np.abs(r.tip_deflection)))
        # the inertia change rho A L delta(t)^2 (an upper bound for a monotone shape) acting
        # over the swing: int dJ |dtheta/dt| dt / I_total, twice for margin
        swing = np.abs(r.tip_deflection) ** 2 * np.abs(r.hub_rate)
        bound = (2 * p.mass_per_length * p.length / i_total
                 * float(np.sum(0.5 * (swing[1:] + swing[:-1]) * np.diff(r.t))))
        rows.append(_row(
            "rest angle", "rigid body after the bang-bang: θ = u (t_switch − t_on)² / "
            f"I_total, I_total = I_h + ρAL³/3 (exact {exact:.6f} rad)",
            f"final hub angle after {case.t_end:g} s, ζ = {p.damping_ratio:g} [rad]",
            float(c["rigid_angle"]), case.model, float(r.hub_angle[-1]), err,
            max(bound, 1e-6),
            f"∫H dt = I_total θ + second-order terms: the deflection changes the inertia by "
            f"up to ρAL δ(t)² during the swing (peak tip deflection {1e3 * delta:.3g} mm); "
            "bound 2 ρAL ∫ δ² |θ̇| dt / I_total"))
        st = style(case.model)
        ax.plot(r.t, r.hub_angle - c["rigid_angle"], color=st["color"],
                linestyle=st["linestyle"], label=st.get("label", case.model))
        data[f"t_{case.model}"] = r.t
        data[f"hub_angle_{case.model}"] = r.hub_angle
    ax.set(xlabel="time t [s]", ylabel="θ − θ_rigid [rad]", ylim=(-0.05, 0.05),
           title="damped link after the bang-bang")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return rows, _save(fig, out, "validation_rest_angle", data)


# ------------------------------------------------------------------------------ cantilever
def _cantilever(c):
    # Exudyn Examples/ANCFcantileverTest.py: L = 2 m, E = 2.07e11 Pa, rho = 7800 kg/m^3,
    # b = h = 0.1 m, tip force 3EI/L^2 downwards; its converged tip displacement, which
    # agrees with the extensible elastica
    ref = np.array([-0.508537304, -1.207239855])
    L, E, rho, b, h = 2.0, 2.07e11, 7800.0, 0.1, 0.1
    A, I = b * h, b * h**3 / 12
    n = int(c["cantilever_elements"])
    tip = static_tip_displacement(L, n, bending_stiffness=E * I, axial_stiffness=E * A,
                                  mass_per_length=rho * A, force=(0.0, -3 * E * I / L**2))
    bound = 5e-9 * (64 / n) ** 4
    rows = []
    for k, axis in enumerate("xy"):
        rows.append(_row("cantilever", "Exudyn Examples/ANCFcantileverTest.py (converged "
                         "tip; the extensible elastica)", f"tip displacement {axis} [m]",
                         float(ref[k]), f"ancf ({n} elements)", float(tip[k]),
                         float(tip[k] - ref[k]), bound,
                         "h^4 convergence from 5e-9 m at 64 elements (measured 1.0e-9, "
                         "1.6e-9 m there: tests/test_ancf.py): 5e-9 (64/N)^4"))
    return rows


# ------------------------------------------------------------------------------- spin-ups
def _first_clamped_omega(p) -> float:
    return float(solve_modes(BeamProblem.from_params(p, root="clamped"), 1).omega[0])


def _crossing_time(drive: SpinUp, omega_c: float) -> float:
    """Time [s] the prescribed rate first reaches omega_c (nan if never)."""
    if abs(drive.omega) <= omega_c:
        return float("nan")
    return float(brentq(lambda t: drive.rate(t) - omega_c, 0.0, drive.t_ramp))


def _spin_up(run, c, beam, out):
    """A spin-up beam (``beam`` = "kane" or "simo"): the ANCF reference with its convergence
    evidence, the stiffened AMM against it, the linear models' validity against the time the
    rate passes the first clamped frequency."""
    source, _ = SPIN_UP[beam]
    omegas = c[f"{beam}_omegas"]
    rows, validity, conv = [], [], []
    ref_settings = c[f"{beam}_reference"]
    fig, axes = new_figure(len(omegas), 1, figsize=(8, 2.7 * len(omegas)), sharex=True,
                           squeeze=False)
    data = {}
    for ax, omega in zip(axes[:, 0], omegas):
        tag = f"{omega:g}"
        ancf = {(int(dict(cs.settings)["n_elements"]), float(dict(cs.settings)["dt"])): (cs, r)
                for group in (f"{beam}_{tag}", f"{beam}_{tag}_dt")
                for cs, r in run.select(group=group, model="ancf")}
        key = (int(ref_settings["n_elements"]), float(ref_settings["dt"]))
        ref_case, ref = ancf[key]
        peak = float(np.max(np.abs(ref.tip_deflection)))

        def change(k):
            return float(np.max(np.abs(ancf[k][1].tip_deflection - ref.tip_deflection)) / peak)

        finer_mesh = [k for k in ancf if k[1] == key[1] and k[0] > key[0]]
        finer_step = [k for k in ancf if k[0] == key[0] and k[1] < key[1]]
        if finer_mesh and finer_step:
            mesh_k, step_k = max(finer_mesh), min(finer_step, key=lambda k: k[1])
            d_mesh, d_step = change(mesh_k), change(step_k)
            ref_error = d_mesh + d_step
            for k, (cs, r) in sorted(ancf.items()):
                conv.append({"Ω [rad/s]": omega, "elements": k[0], "dt [s]": k[1],
                             "peak tip [m]": float(np.max(np.abs(r.tip_deflection))),
                             "max |Δ| / peak vs the reference [-]": change(k)})
            why_ref = (f"reference {key[0]} el./dt {key[1]:g} s; it changes by {d_mesh:.2g} "
                       f"of the peak with {mesh_k[0]} elements and by {d_step:.2g} with dt "
                       f"{step_k[1]:g} s: the sum {ref_error:.2g}")
        else:
            ref_error = float(c[f"{beam}_reference_error"][tag])
            why_ref = (f"coarse reference {key[0]} el./dt {key[1]:g} s, {ref_error:g} of the "
                       "peak from 32 el./dt 2.5e-3 s (measured in this study's full run)")
        st = style("ancf")
        ax.plot(ref.t, ref.tip_deflection, color=st["color"], lw=3.5, alpha=0.5,
                label=f"ANCF {key[0]} el.")
        data[f"t_{tag}"] = ref.t
        data[f"tip_ancf_{tag}"] = ref.tip_deflection
        length = ref_case.params.length
        omega_c = _first_clamped_omega(ref_case.params)
        t_cross = _crossing_time(ref_case.drive, omega_c)
        failed = {cs.key(): msg for cs, msg in run.failures}
        for cs in (k for k in run.cases if k.group == f"{beam}_models_{tag}"):
            r = run.result(cs)
            stiff = bool(getattr(get_model(cs.model).make_settings(cs.settings_dict),
                                 "geometric_stiffening", False))
            label = f"{cs.model}{' stiffened' if stiff else ' linear'}"
            message = r.message if r is not None else failed.get(cs.key(), "not run")
            event = re.search(r"from t = ([0-9.eE+-]+) s on", message) or re.search(
                r"at t = ([0-9.eE+-]+) s", message)
            peak_msg = re.search(r"\(peak ([0-9.eE+-]+) m\)", message)
            validity.append({"Ω [rad/s]": omega, "model": label,
                             "success": bool(r is not None and r.success),
                             "invalid from [s]": float(event.group(1)) if event and (
                                 r is None or not r.success) else float("nan"),
                             "first clamped ω [rad/s]": omega_c,
                             "rate passes it at [s]": t_cross,
                             "peak of the linear solution [m]": float(peak_msg.group(1))
                             if peak_msg else float("nan"),
                             "message": message.split(";")[0]})
            if r is None:
                continue
            if stiff and r.success:
                window = ref.t <= r.t[-1] + 1e-9
                tip = np.interp(ref.t[window], r.t, r.tip_deflection)
                err = float(np.max(np.abs(tip - ref.tip_deflection[window])) / peak)
                coef = float(c["amm_kane_coefficient"])
                rows.append(_row(
                    beam, f"{source} beam; reference: ANCF converged in mesh and step "
                    "(this study)",
                    f"peak |tip deflection|, Ω = {tag} rad/s, 0-{r.t[-1]:g} s [m] "
                    "(error: the history's max |Δ tip| / the reference's peak [-])",
                    peak, f"amm stiffened ({r.stats.get('shapes')} basis, "
                    f"{cs.settings_dict.get('n_modes')} modes)", float(np.max(np.abs(tip))),
                    err, coef * (peak / length) ** 2 + ref_error,
                    "the AMM keeps the foreshortening to second order in the deflection, so "
                    f"its relative error is of order (δ/L)²: bound {coef:g} (δ_peak/L)² with "
                    f"δ_peak/L = {peak / length:.3g} (this run's error / (δ_peak/L)²: "
                    f"{err / (peak / length) ** 2:.2g}; 0.26-0.38 over both beams' full runs) "
                    f"+ the reference's error ({why_ref})"))
            st = style(cs.model)
            ax.plot(r.t, r.tip_deflection, color=st["color"],
                    linestyle=st["linestyle"] if stiff else ":", label=label)
            data[f"t_{label.replace(' ', '_')}_{tag}"] = r.t
            data[f"tip_{label.replace(' ', '_')}_{tag}"] = r.tip_deflection
        lo, hi = min(ref.tip_deflection.min(), 0), max(ref.tip_deflection.max(), 0)
        ax.set(ylabel="tip deflection [m]", title=f"Ω = {tag} rad/s",
               ylim=(1.3 * lo - 0.05, 1.3 * hi + 0.05))
        if np.isfinite(t_cross):
            ax.axvline(t_cross, color="0.5", ls=":", lw=0.8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[-1, 0].set(xlabel="time t [s] (dotted line: the rate passes the first clamped "
                           "frequency)")
    name = _save(fig, out, f"validation_{beam}", data, hspace=0.4)
    return rows, pd.DataFrame(validity), pd.DataFrame(conv), name


def _spin_up_text(beam, c, coarse, rows, validity, conv, name):
    source, beam_text = SPIN_UP[beam]
    ref = c[f"{beam}_reference"]
    lin = validity[validity["model"].str.endswith("linear")]
    omega_c = validity["first clamped ω [rad/s]"].iloc[0]
    lines = [
        f"{beam_text}; θ(t) = SpinUp(Ω, T = {c['kane_t_ramp']:g} s), run to 20 s"
        + (" (coarse: the floating-frame runs on Kane's beam to 10 s)" if coarse
           and beam == "kane" else "") + ". Reference: the ANCF model at "
        f"{ref['n_elements']} elements, dt {ref['dt']:g} s"
        + (" (convergence evidence below)." if not conv.empty else
           " (coarse: convergence evidence in the full version)."),
        "",
    ]
    if beam == "simo":
        lines += [
            "What the paper reports, quoted qualitatively only (no digitised curves here): it "
            "shows this spin-up at Ω = 4 and Ω = 10 rad/s, and at Ω = 10 rad/s the linear "
            "floating-frame (\"structural dynamics\") formulation diverges while the "
            "geometrically exact beam stays bounded. This study reproduces that: the ANCF and "
            "the stiffened AMM stay bounded and agree, and the linear models are flagged and "
            "diverge (below). Here the beam's first clamped frequency is "
            f"{omega_c:.3g} rad/s, so Ω = 4 rad/s lies just above it too, and the linear "
            "solution diverges there as well, only later and more slowly (growth rate "
            "√(Ω² − ω₁²) ≈ 1.2 rad/s once the rate is past ω₁).",
            ""]
    lines += [f"![{beam}]({name}.png)", "", _table(rows), ""]
    if not conv.empty:
        lines += ["Convergence of the ANCF reference (mesh and step):", "",
                  markdown_table(conv), ""]
    lines += [
        f"**The linear floating-frame models (the AMM without stiffening, the CMS) are "
        f"outside their validity range in these spin-ups**: the beam's first clamped "
        f"frequency is {omega_c:.3g} rad/s, below every final rate here, and past it the "
        "linear models soften without bound (dynamic softening, Kane et al. 1987). Each run "
        "stops with a failure message, flagged no later than the rate passes that frequency: "
        "the softening already amplifies the deflection beyond the validity checks (the "
        "missing stiffening estimated > 10 % of the tip, then the deflection beyond 0.15 L), "
        "and past it the linear solution grows without bound (its peak below).",
        "",
        *[f"- Ω = {r['Ω [rad/s]']:g} rad/s: {r['model']} flagged from t = "
          f"{r['invalid from [s]']:.3g} s; the rate passes {r['first clamped ω [rad/s]']:.3g} "
          f"rad/s at t = {r['rate passes it at [s]']:.3g} s; the linear solution then reaches "
          f"{r['peak of the linear solution [m]']:.3g} m."
          for _, r in lin.iterrows()],
        "",
        markdown_table(lin[["Ω [rad/s]", "model", "success", "invalid from [s]",
                            "rate passes it at [s]", "peak of the linear solution [m]",
                            "message"]]),
        "",
    ]
    return lines


# ------------------------------------------------------------------- convergence orders
def _fit_order(h, err, h_ref=None):
    """Least-squares order p and constant of err = C h^p (or C (h^p − h_ref^p), the error
    measured against a reference run with its own error C h_ref^p), in log space."""
    h, err = np.asarray(h, float), np.asarray(err, float)
    if h_ref is None:
        slope, _ = np.polyfit(np.log(h), np.log(err), 1)
        return float(slope)
    def res(x):
        return x[0] + np.log(np.abs(h ** x[1] - h_ref ** x[1])) - np.log(err)
    p0 = np.polyfit(np.log(h), np.log(err), 1)[0]
    sol = least_squares(res, [np.log(err[0]) - p0 * np.log(h[0]), p0])
    return float(sol.x[1])


def _order_why(c, text):
    return (f"|observed − expected| ≤ {c['order_bound']:g}: the pre-asymptotic terms of the "
            "error expansion bend the fitted slope by less than that on this range (the local "
            "orders listed below the table), while a lost order (a non-smooth input, a Newton "
            "tolerance floor, a wrong element or integrator) shows as ≥ 1; " + text)


def _table1_frequencies(c):
    """The Table I link, the number of frequencies the convergence fits use, and their exact
    values (the beam's frequency equation) [Hz]."""
    p = LinkParams.from_preset("paper_table1")
    n = int(c["frequency_modes"])
    return p, n, solve_modes(BeamProblem.from_params(p), n).frequency_hz


def _mesh_order(c):
    """ANCF frequency error vs number of elements (expected h^4) and the CMS vs mesh size."""
    p, n, exact = _table1_frequencies(c)
    counts = [int(k) for k in c["ancf_mesh_elements"]]
    table, rows = [], []
    errs = np.array([natural_frequencies("ancf", p, n, {"n_elements": k}) / exact - 1
                     for k in counts])
    for k, e in zip(counts, errs):
        table.append({"series": "ANCF", "elements": k, "mesh size [m]": p.length / k,
                      **{f"f{j + 1} error": float(e[j]) for j in range(n)}})
    for j in range(n):
        bh = np.array([_beta_h(p, exact[j], k) for k in counts])
        use = bh <= 1.0            # asymptotic range: a wavelength resolved by ≥ 2π elements
        if use.sum() < 2:
            continue
        obs = _fit_order(np.array(counts, float)[use] ** -1.0, errs[use, j])
        rows.append(_row(
            "convergence", "Strang & Fix (1973), ch. 6: Hermite-cubic eigenvalues, error "
            "O(h^{2(p+1-m)}) = O(h^4) (p = 3, m = 2); reference the frequency equation",
            f"mesh order, ANCF f{j + 1} (Table I hub) vs elements "
            f"{', '.join(str(k) for k, u in zip(counts, use) if u)} [-]",
            4.0, "ancf", obs, obs - 4.0, float(c["order_bound"]),
            _order_why(c, f"fit on the elements with βh ≤ 1 (β the mode's wavenumber)")))
    # the CMS: observed only (the limit is the 3D solid, which differs from the
    # Euler-Bernoulli frequency equation by its Poisson and shear effects, and the clamped
    # root face's strain singularity sets the rate, so no order against the equation can be
    # claimed)
    cms_rows = []
    sizes = [None] + [float(s) for s in c.get("cms_mesh_sizes", [])]
    if len(sizes) > 1:
        for s in sizes:
            settings = {"mesh_size": s} if s is not None else None
            report_step(f"mesh orders: cms, mesh size {s if s is not None else 'default'}")
            f = natural_frequencies("cms", p, n, settings)
            h = get_model("cms").make_settings(settings or {}).resolved_mesh_size(p)
            cms_rows.append({"series": "CMS", "elements": float("nan"),
                             "mesh size [m]": float(h) if h is not None else float("nan"),
                             **{f"f{j + 1} error": float(f[j] / exact[j] - 1)
                                for j in range(n)}})
        f0 = natural_frequencies("cms", p, n, {"mesh_size": 0.01, "poisson_ratio": 0.0})
        cms_rows.append({"series": "CMS ν = 0", "elements": float("nan"),
                         "mesh size [m]": 0.01,
                         **{f"f{j + 1} error": float(f0[j] / exact[j] - 1) for j in range(n)}})
    return rows, pd.DataFrame(table + cms_rows)


def _modes_order(c):
    """AMM with clamped (Ritz) modes on the free hub: frequency error vs number of modes."""
    p, n, exact = _table1_frequencies(c)
    counts = [int(k) for k in c["amm_mode_counts"]]
    table, errs = [], []
    for k in counts:
        report_step(f"mode orders: amm, {k} clamped modes")
        f = natural_frequencies("amm", p, min(k, n), {"n_modes": k, "shapes": "clamped"})
        e = np.full(n, np.nan)
        e[:len(f)] = f / exact[:len(f)] - 1
        errs.append(e)
        table.append({"series": "AMM clamped modes", "modes": k,
                      **{f"f{j + 1} error": float(e[j]) for j in range(n)}})
    errs = np.array(errs)
    use = np.array(counts) >= int(c["amm_mode_fit_from"])
    rows = []
    for j in range(n):
        obs = -_fit_order(np.array(counts, float)[use], errs[use, j])
        rows.append(_row(
            "convergence", "Rayleigh-Ritz (Strang & Fix 1973, ch. 6): the eigenvalue error is "
            "the energy norm² of the mode's truncation; derivation below: n^-7",
            f"modes order, AMM clamped basis on the Table I hub, f{j + 1} vs n = "
            f"{counts[int(np.argmax(use))]}-{counts[-1]} [-]", 7.0, "amm", obs, obs - 7.0,
            float(c["order_bound"]), _order_why(c, f"fit on n ≥ {c['amm_mode_fit_from']}")))
    return rows, pd.DataFrame(table)


def _modes_tip(run):
    """The AMM's tip and hub histories against its number of hub modes (observed only)."""
    series = sorted(((int(dict(cs.settings)["n_modes"]), r)
                     for cs, r in run.select(group="modes_tip") if r.success),
                    key=lambda x: x[0])
    if len(series) < 2:
        return pd.DataFrame()
    n_ref, ref = series[-1]
    tip, hub = (float(np.max(np.abs(ref.tip_deflection))),
                float(np.max(np.abs(ref.hub_angle))))
    return pd.DataFrame([{"modes": n, "reference modes": n_ref,
                          "max |Δ tip| / peak [-]": float(
                              np.max(np.abs(r.tip_deflection - ref.tip_deflection)) / tip),
                          "max |Δ hub angle| / peak [-]": float(
                              np.max(np.abs(r.hub_angle - ref.hub_angle)) / hub)}
                         for n, r in series[:-1]])


DT_SERIES = {"dt_amm": ("amm", 4.0, "RK4 (Butcher 2008, §32): global error O(dt^4)"),
             "dt_ancf": ("ancf", 2.0, "generalized-α (Chung & Hulbert 1993, J. Appl. Mech. "
                                      "60): second order for every ρ∞"),
             "dt_cms": ("cms", 2.0, "generalized-α with ρ∞ = 1, the trapezoidal rule "
                                    "(Chung & Hulbert 1993): second order")}


def _dt_order(run, c):
    rows, table = [], []
    for group, (model, expected, source) in DT_SERIES.items():
        series = sorted(((float(dict(cs.settings)["dt"]), r)
                         for cs, r in run.select(group=group) if r.success), key=lambda x: x[0])
        if len(series) < 3:
            continue
        h_ref, ref = series[0]
        peak = float(np.max(np.abs(ref.tip_deflection)))
        h = np.array([s[0] for s in series[1:]])
        err = np.array([np.max(np.abs(r.tip_deflection - ref.tip_deflection)) / peak
                        for _, r in series[1:]])
        for hh, e in zip(h, err):
            table.append({"series": model, "dt [s]": hh, "max |Δ tip| / peak vs finest [-]":
                          float(e), "reference dt [s]": h_ref})
        obs = _fit_order(h, err, h_ref)
        rows.append(_row(
            "convergence", source + "; reference the same model at the smallest dt",
            f"time-step order, {model} tip history (Table I, SpinUp 2 rad/s over 0.5 s), dt "
            f"= {', '.join(f'{x:g}' for x in h)} s vs {h_ref:g} s [-]",
            expected, model, obs, obs - expected, float(c["order_bound"]),
            _order_why(c, "fit of C (dt^p − dt_ref^p), the reference's own error modelled")))
    return rows, pd.DataFrame(table)


def _pct(frame, n, column) -> str:
    """frame's value in ``column`` at ``modes == n``, as a percentage (— if absent)."""
    if frame.empty or not (frame["modes"] == n).any():
        return "—"
    return f"{100 * float(frame[frame['modes'] == n][column].iloc[0]):.2g} %"


def _local_slopes(x, e):
    x, e = np.asarray(x, float), np.asarray(e, float)
    return np.log(e[:-1] / e[1:]) / np.log(x[:-1] / x[1:])


def _convergence_figure(mesh, modes, dt, out):
    fig, axes = new_figure(1, 3, figsize=(12, 4))
    n = len([k for k in mesh.columns if k.endswith(" error")])
    ancf = mesh[mesh["series"] == "ANCF"]
    for j in range(n):
        axes[0].loglog(ancf["elements"], np.abs(ancf[f"f{j + 1} error"]), "o-",
                       label=f"ANCF f{j + 1}")
    x = np.array([4.0, 32.0])
    axes[0].loglog(x, 0.3 * (x / 4) ** -4.0, "k:", label="slope −4")
    axes[0].set(xlabel="elements", ylabel="|f / f_exact − 1|", title="mesh (ANCF)")
    for j in range(n):
        axes[1].loglog(modes["modes"], np.abs(modes[f"f{j + 1} error"]), "o-",
                       label=f"AMM clamped f{j + 1}")
    x = np.array([8.0, 16.0])
    axes[1].loglog(x, 1e-6 * (x / 8) ** -7.0, "k:", label="slope −7")
    axes[1].set(xlabel="modes n", title="modes (AMM, clamped basis, free hub)")
    for model in dict.fromkeys(dt["series"]) if not dt.empty else []:
        sel = dt[dt["series"] == model]
        st = style(model)
        axes[2].loglog(sel["dt [s]"], sel["max |Δ tip| / peak vs finest [-]"], "o-",
                       color=st["color"], label=st.get("label", model))
    x = np.array([2.5e-4, 2e-3])
    axes[2].loglog(x, 1e-3 * (x / 2e-3) ** 2, "k:", label="slope 2")
    axes[2].loglog(x, 1e-7 * (x / 2e-3) ** 4, "k--", label="slope 4")
    axes[2].set(xlabel="dt [s]", ylabel="max |Δ tip| / peak", title="time step")
    axes[1].set(ylabel="|f / f_exact − 1|")
    ticks = [sorted(set(ancf["elements"].astype(int))), [k for k in (2, 4, 8, 16) if k in set(modes["modes"])],
             sorted(set(dt["dt [s]"])) if not dt.empty else []]
    for ax, tick in zip(axes, ticks):
        _plain_log(ax, "xy")
        ax.set_xticks(tick, [f"{t:g}" for t in tick])
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    frame = pd.concat([mesh.assign(panel="mesh"), modes.assign(panel="modes"),
                       dt.assign(panel="dt")], ignore_index=True)
    return _save(fig, out, "validation_convergence", frame, wspace=0.9)


# ------------------------------------------------------------------------- linear plants
def _oscillatory_hz(poles, n):
    w = np.sort(np.abs(poles[np.abs(poles) > 1e-3]))
    return w[::2][:n] / (2 * np.pi)          # each undamped pole pair once


def _rhp_zero(G) -> float:
    import control as ct
    z = np.asarray(ct.zeros(G))
    real = z[np.abs(z.imag) <= 1e-6 * np.maximum(np.abs(z), 1.0)].real
    real = real[real > 0]
    return float(real.min()) if real.size else float("nan")


def _plants(c):
    """Each model's plant about rest: poles against the frequency equation, the endpoint
    channel's RHP zero against the FE."""
    n = int(c["frequency_modes"])
    cms_settings = c.get("cms_frequency_settings") or None
    n_fe = int(c["fe_elements"])
    n_amm = int(c["plant_amm_modes"])
    rows, table = [], []
    for m_p in c["plant_payloads"]:
        p = LinkParams.from_preset("paper_table1").replace(damping_ratio=0.0,
                                                           payload_mass=float(m_p))
        case = "Table I" + (f", payload {m_p:g} kg" if m_p else "")
        exact = solve_modes(BeamProblem.from_params(p), n).frequency_hz
        sigma_fe = _fe_endpoint_zero(p, n_fe)
        fe_err = 2 * abs(sigma_fe - _fe_endpoint_zero(p, n_fe // 2))
        for model in MODELS:
            report_step(f"plants: {case}, {model}")
            settings = {"amm": {"n_modes": n_amm}, "cms": cms_settings, "ancf": None}[model]
            G = linearize(model, p, outputs=("hub_angle", "endpoint"), settings=settings)
            f = _oscillatory_hz(G.poles(), n)
            f_own = natural_frequencies(model, p, n, settings)
            own = float(np.max(np.abs(f / f_own - 1)))
            for k in range(n):
                bound, why = _model_bound(model, p, exact[k], c, settings if model == "cms"
                                          else None)
                rows.append(_row("plants", FREQ_EQ + "; poles of flm_exu.linearize",
                                 f"{case}: pole |s|/2π, mode {k + 1} [Hz]", float(exact[k]),
                                 model, float(f[k]), float(f[k] / exact[k] - 1), bound,
                                 why + " (the plant's poles are the model's own frequencies: "
                                 f"max |f_pole / natural_frequencies − 1| = {own:.2g})"))
            sigma = _rhp_zero(G[1, 0])
            if model == "cms":
                bound = float(c["cms_frequency_bound"])
                why = ("the CMS's frequency bound (the zero is the frequency of the link with "
                       "its tip held on the arc, the same solid and truncation errors)")
                est = float("nan")
            elif model == "amm":
                sigma2 = _rhp_zero(linearize(model, p, outputs=("endpoint",),
                                             settings={"n_modes": 2 * n_amm}))
                est = abs(sigma - sigma2)
                bound = (2 * est + fe_err) / sigma_fe
                why = (f"a-posteriori: twice the change from {n_amm} → {2 * n_amm} hub modes "
                       f"({est:.2g} rad/s; for an error ∝ n^-q, q ≥ 1, and monotone, as "
                       "measured, the error is ≤ that) + the FE's own error (twice its change "
                       f"from {n_fe // 2} to {n_fe} elements, {fe_err:.2g} rad/s), relative")
            else:
                n_el = get_model("ancf").make_settings({}).n_elements
                est = abs(_fe_endpoint_zero(p, n_el) - sigma_fe)
                plant = get_model("ancf").load().linear_plant(
                    p, get_model("ancf").make_settings({}))
                roundoff = abs(sigma - _pencil_zero(plant.mass, plant.stiffness, plant.input,
                                                    plant.outputs["endpoint"][0]))
                bound = (2 * est + roundoff + fe_err) / sigma_fe
                why = (f"twice the discretisation error of {n_el} Hermite cubics, measured on "
                       f"the same-mesh FE ({est:.2g} rad/s; the ANCF cable at rest is that "
                       "bending element plus its axial part: its plant's pencil zero is the "
                       "same-mesh FE's to 1e-9, table below) + the round-off of "
                       f"control.zeros on this plant (its difference from the pencil zero, "
                       f"{roundoff:.2g} rad/s) + the FE's own error ({fe_err:.2g} rad/s), "
                       "relative")
            rows.append(_row("plants", FE_SRC + f": zero of torque → endpoint, {n_fe} "
                             "elements (Cannon & Schmitz 1984: non-minimum phase)",
                             f"{case}: endpoint channel's real RHP zero σ [rad/s]", sigma_fe,
                             model, sigma, sigma / sigma_fe - 1, bound, why))
            table.append({"case": case, "model": model, "states": G.nstates,
                          "pole frequencies [Hz]": ", ".join(f"{x:.5g}" for x in f),
                          "RHP zero σ [rad/s]": sigma, "FE σ [rad/s]": sigma_fe,
                          "change with refinement [rad/s]": est})
    p = LinkParams.from_preset("paper_table1").replace(damping_ratio=0.0)
    sigma_fe = _fe_endpoint_zero(p, n_fe)
    ancf_zero = []
    for k in c["ancf_zero_elements"]:
        settings = {"n_elements": int(k)}
        G = linearize("ancf", p, outputs=("endpoint",), settings=settings)
        sigma, same = _rhp_zero(G), _fe_endpoint_zero(p, int(k))
        plant = get_model("ancf").load().linear_plant(
            p, get_model("ancf").make_settings(settings))
        pencil = _pencil_zero(plant.mass, plant.stiffness, plant.input,
                              plant.outputs["endpoint"][0])
        ancf_zero.append({"elements": int(k), "states": G.nstates,
                          "ANCF σ, control.zeros [rad/s]": sigma,
                          "ANCF σ, its M, K pencil [rad/s]": pencil,
                          "same-mesh FE σ [rad/s]": same,
                          "zeros / same-mesh FE − 1": sigma / same - 1,
                          "pencil / same-mesh FE − 1": pencil / same - 1,
                          f"zeros / FE({n_fe}) − 1": sigma / sigma_fe - 1})
    return rows, pd.DataFrame(table), pd.DataFrame(ancf_zero)


def _plants_figure(rows, out):
    frame = pd.DataFrame(rows)
    fig, axes = new_figure(1, 2, figsize=(10, 4.2))
    for ax, kind in zip(axes, ("pole", "zero")):
        sel = frame[frame["quantity"].str.contains(kind)]
        labels = list(dict.fromkeys(sel["quantity"]))
        for j, model in enumerate(MODELS):
            s = sel[sel["model"] == model]
            st = style(model)
            x = [labels.index(q) + 0.12 * (j - 1) for q in s["quantity"]]
            ax.semilogy(x, np.maximum(np.abs(s["error"]), 1e-16), "o", color=st["color"],
                        label=st.get("label", model))
            ax.semilogy(x, s["bound"], "_", color=st["color"], markersize=12)
        ax.set_xticks(range(len(labels)), [q.split(" [")[0].replace("Table I", "T.I")
                                           .replace("endpoint channel's real RHP zero σ",
                                                    "RHP zero")
                                           .replace("pole |s|/2π, ", "")
                                           for q in labels], fontsize=6, rotation=70)
        ax.set_ylim(1e-16 if kind == "pole" else 1e-7, 1.0)
        _plain_log(ax)
        ax.grid(alpha=0.3, which="both")
        ax.set(ylabel="relative error (dash: bound)",
               title="poles vs the frequency equation" if kind == "pole"
               else "endpoint zero vs the FE")
        ax.legend(fontsize=7, loc="lower right" if kind == "zero" else "center right")
    return _save(fig, out, "validation_plants", frame, bottom=1.6, wspace=1.0)


# ---------------------------------------------------------------------------------- energy
def _energy(run):
    rows = []
    for case, r in run.select():
        scale = float(np.max(np.abs(r.energy.input_work)))
        res = float(np.max(np.abs(r.energy_residual)) / scale) if scale > 0 else 0.0
        limit = float(get_model(case.model).make_settings(case.settings_dict).max_energy_residual)
        rows.append({"case": case.label(), "model": case.model, "success": bool(r.success),
                     "residual / max|input work| [-]": res, "limit": limit})
    frame = pd.DataFrame(rows)
    worst = frame.loc[frame.groupby("model")["residual / max|input work| [-]"].idxmax()]
    out_rows = [_row("energy", "energy balance input work = mechanical + dissipated",
                     f"largest relative residual over {int((frame['model'] == m).sum())} "
                     f"runs (worst: {lab}) [-]", 0.0, m, v, v, lim,
                     "the model's own validity limit max_energy_residual (a run beyond it "
                     "is cut and marked failed; the linear spin-ups of sections 5 and 6 count "
                     "on their valid part)")
                for m, lab, v, lim in zip(worst["model"], worst["case"],
                                          worst["residual / max|input work| [-]"],
                                          worst["limit"])]
    return out_rows, frame


def _energy_figure(frame, out):
    fig, ax = new_figure(1, 1, figsize=(8, 3.5))
    for k, model in enumerate(MODELS):
        sel = frame[frame["model"] == model]
        st = style(model)
        ax.semilogy(np.arange(len(sel)) + 0.2 * k,
                    np.maximum(sel["residual / max|input work| [-]"], 1e-16), "o",
                    color=st["color"], label=st.get("label", model))
    ax.axhline(0.01, color="0.5", ls=":", lw=0.8)
    ax.set(xlabel="run (study order, per model)", ylabel="max |residual| / max |W_in| [-]",
           title="energy balance of every run")
    _plain_log(ax)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return _save(fig, out, "validation_energy", frame)


def _table(rows, floatfmt: str = ".6g") -> str:
    frame = pd.DataFrame(rows)[["source", "quantity", "reference", "model", "value", "error",
                                "bound", "within", "why this bound"]]
    return markdown_table(frame, floatfmt=floatfmt)   # enough digits to see a quoted value


def report(study, run, out: Path, coarse: bool = False) -> list[str]:
    """Write VALIDATION.md, validation.csv and the figures into ``out``; returns the names."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    c = _config(study, coarse)
    written = []

    def timed(label, fn, *args):
        """Run a step of the report, with a progress line; its time goes to the study's
        timings file (not tracked), not to the report."""
        report_step(label)
        t0 = time.perf_counter()
        value = fn(*args)
        record_timing(f"report: {label}", "report", time.perf_counter() - t0)
        return value

    cases = _frequency_cases(c)
    quoted_rows = _quoted_rows(c)
    freq_rows, freq_frame, computed = timed("frequencies", _frequencies, c, cases)
    written.append(timed("figure validation_frequencies", _frequency_figure, freq_frame, out,
                         "validation_frequencies",
                         "natural frequencies vs the frequency equation",
                         "|f / f_exact − 1| [-]"))
    fe_rows, fe_frame = timed("FE check", _fe_check, c, cases, computed)
    written.append(timed("figure validation_fe", _frequency_figure, fe_frame, out,
                         "validation_fe", "frequencies vs the independent Hermite FE",
                         "|f / f_FE − 1| [-]"))
    rest_rows, name = timed("rest angle", _rest_angle, run, c, out)
    written.append(name)
    cant_rows = timed("cantilever", _cantilever, c)
    spin = {}
    for beam in ("kane", "simo"):
        spin[beam] = timed(f"spin-up beam {beam}", _spin_up, run, c, beam, out)
        written.append(spin[beam][3])
    mesh_rows, mesh = timed("mesh orders", _mesh_order, c)
    mode_rows, modes = timed("mode orders", _modes_order, c)
    tip_modes = _modes_tip(run)
    dt_rows, dt = timed("time-step orders", _dt_order, run, c)
    written.append(timed("figure validation_convergence", _convergence_figure, mesh, modes,
                         dt, out))
    plant_rows, plants, ancf_zero = timed("plants", _plants, c)
    written.append(timed("figure validation_plants", _plants_figure, plant_rows, out))
    energy_rows, energy_frame = timed("energy balance", _energy, run)
    written.append(timed("figure validation_energy", _energy_figure, energy_frame, out))
    report_step("tables and VALIDATION.md")

    conv_rows = mesh_rows + mode_rows + dt_rows
    all_rows = (quoted_rows + freq_rows + fe_rows + rest_rows + cant_rows + spin["kane"][0]
                + spin["simo"][0] + conv_rows + plant_rows + energy_rows)
    table = pd.DataFrame(all_rows)
    write_csv(table, out / "validation.csv", index=False)
    validity = pd.concat([v.assign(beam=b) for b, (_, v, _, _) in spin.items()],
                         ignore_index=True)
    write_csv(validity, out / "validation_spin_up_validity.csv", index=False)
    write_csv(ancf_zero, out / "validation_ancf_zero.csv", index=False)
    written += ["validation.csv", "validation_spin_up_validity.csv", "validation_ancf_zero.csv"]
    outside = table[~table["within"]]
    expected = {case.key(): check for case, check, _ in run.expected_failures}
    failures = [f"- {case.label()}: {msg.split(';')[0]}"
                + (f" (expected: its {expected[case.key()]} check)" if case.key() in expected
                   else "") for case, msg in sorted(run.failures, key=_failure_order)]

    lines = [
        "# Validation: every external reference in one report",
        "",
        f"Written by `flm-study run validation{' --coarse' if coarse else ''}`"
        f"{' (coarse CI settings)' if coarse else ''}; its run times are in "
        "`timings_validation.csv` (not tracked: they change from run to run).",
        "",
        f"**{len(table) - len(outside)} of {len(table)} rows within their bound.**"
        + ("" if outside.empty else " Outside: " + "; ".join(
            f"{r.model}, {r.quantity} (source {r.source})" for r in outside.itertuples())),
        "",
        "Each row: source, quantity, reference value, the model's value, its error, the "
        "bound and why that bound (relative errors for frequencies, zeros and histories, "
        "absolute otherwise; orders as observed − expected). All rows: `validation.csv`.",
        "",
        "**Outside their validity range** (shown here, not hidden; the runs are flagged by "
        "the models' own checks):",
        "",
        "- the linear floating-frame models (AMM without stiffening, CMS) in every spin-up "
        "of sections 5 and 6: past the first clamped frequency they diverge;",
        "- the AMM and the CMS for the large-deflection cantilever of section 4 (0.6 L, linear "
        "in the deformation, valid to 0.15 L): only the ANCF is compared there;",
        "- the AMM with few modes for the tip: the paper's 2 hub modes leave the bang-bang's "
        "tip history " + _pct(tip_modes, 2, "max |Δ tip| / peak [-]") + " off against "
        + (f"{int(tip_modes['reference modes'].iloc[0])} modes" if not tip_modes.empty
           else "the most modes") + " (hub angle "
        + _pct(tip_modes, 2, "max |Δ hub angle| / peak [-]") + "), 4 modes "
        + _pct(tip_modes, 4, "max |Δ tip| / peak [-]") + " (section 7); with the clamped basis "
        "on a free hub 2 modes leave f2 "
        f"{100 * float(modes[modes['modes'] == 2]['f2 error'].iloc[0]):.2g} % high; under a "
        "prescribed motion the hub basis has almost no root curvature (Kane's beam: peak tip "
        "31 % low with 2 hub modes, AMMSettings.shapes), so the AMM takes the clamped basis "
        "there; the root strain needs ≥ 8 hub modes (flm_exu.linearize). With its hub basis "
        "the AMM's frequencies are exact for any n.",
        "",
        SECTIONS[0] + " vs the frequency equation",
        "",
        "`natural_frequencies(model, p, n)` against the roots of the frequency equation "
        "(`BeamProblem.from_params`, `solve_modes`). Error: f / f_exact − 1. First the "
        "equation itself: its roots in the hub's two limits against the eigenvalues λ = βL "
        "a textbook prints (Blevins 1979, Table 8-1), and the reference values the project "
        "quotes (docs/design.md; the tests hold the models to them) against its roots "
        "(error: root − quoted, absolute):",
        "",
        _table(quoted_rows, ".10g"),
        "",
        "![frequencies](validation_frequencies.png)",
        "",
        _table(freq_rows),
        "",
        SECTIONS[1] + " of the frequencies",
        "",
        f"An Euler–Bernoulli beam of {c['fe_elements']} Hermite-cubic elements with the hub "
        "(and a joint spring's gearbox side), payload mass and inertia, written in "
        "studies/validation.py with numpy/scipy only (shift-inverted `scipy.linalg.eigh` of K, M; nothing "
        "from the package's models or its frequency equation). Same cases as section 1, the "
        "clamped-free limit with the finite J_h itself. Error: f / f_FE − 1.",
        "",
        f"![FE](validation_fe.png)",
        "",
        _table(fe_rows),
        "",
        SECTIONS[2],
        "",
        "After the bang-bang the total angular momentum is zero, so a damped link comes to "
        "rest at the rigid-body angle. Table I link with damping ratio 0.05, every model, "
        "4 s. Error: final angle − 0.664622 rad.",
        "",
        "![rest angle](validation_rest_angle.png)",
        "",
        _table(rest_rows),
        "",
        SECTIONS[3] + " vs the extensible elastica",
        "",
        "`static_tip_displacement` (the package's link and clamp, Exudyn's static solver) "
        "against the converged tip of Exudyn's ANCFcantileverTest (deflection 0.6 L). Only "
        "the ANCF model: the AMM and the CMS are linear in the deformation and valid to "
        "0.15 L, far below this load (outside their validity range).",
        "",
        _table(cant_rows),
        "",
        SECTIONS[4] + "'s spin-up beam",
        "",
        *_spin_up_text("kane", c, coarse, *spin["kane"]),
        SECTIONS[5] + "'s spin-up beam",
        "",
        *_spin_up_text("simo", c, coarse, *spin["simo"]),
        SECTIONS[6] + ": mesh, modes and time step",
        "",
        "Observed order: least-squares slope of log(error) against log(h), log(1/n) or "
        "log(dt) over the asymptotic range, against the expected order of the method.",
        "",
        "![convergence](validation_convergence.png)",
        "",
        _table(conv_rows),
        "",
        "- **Mesh (ANCF)**: Table I hub frequencies at "
        f"{', '.join(str(k) for k in c['ancf_mesh_elements'])} elements against the "
        "frequency equation (local orders, one element count to the next: "
        + "; ".join(f"f{j + 1}: " + ", ".join(
            f"{s:.2f}" for s in _local_slopes(mesh[mesh['series'] == 'ANCF']['elements'] ** -1.0,
                                               np.abs(mesh[mesh['series'] == 'ANCF'][f'f{j + 1} error'])))
            for j in range(int(c['frequency_modes']))) + ").",
        "- **Modes (AMM)**: with the hub basis the AMM's frequencies are exact for any n (its "
        "modes are the frequency equation's), so the order is measured with the clamped "
        "basis on the free hub, a Rayleigh–Ritz approximation. Expected n^-7: the hub mode "
        "is θx + v(x), v clamped-free with EI v'''' − ω²ρA v = ω²ρA θ x; its clamped-mode "
        "coefficients are c_k ∝ ⟨x, φ_k⟩/(λ_k − ω²) with ⟨x, φ_k⟩ = φ_k''(0)/β_k⁴ ∝ β_k^-2 "
        "(by parts, φ'''' = β⁴φ), so c_k ∝ β_k^-6, and the eigenvalue error, the energy norm² "
        "of the truncation Σ_{k>n} λ_k c_k² ∝ Σ_{k>n} β_k^-8, falls as n^-7 (β_k ≈ (k − ½)π/L). "
        "Local orders (n to the next n) f1: " + ", ".join(f"{-s:.2f}" for s in _local_slopes(
            modes['modes'], np.abs(modes['f1 error']))) + ".",
        "- **Time step**: a smooth case (prescribed SpinUp, C² in the rate) on the Table I "
        "link, 1 s, error against the same model at the smallest dt; every model is valid "
        "there (rate ≤ 2 rad/s, first clamped frequency 20.7 rad/s). The ANCF series uses a "
        "Newton absolute tolerance of 1e-6 N: with the default (3e-3 of the run's force "
        "scale, here 1.1e-3 N) the error stalls at 2.4e-4 of the tip peak from dt = 5e-4 s "
        "down (measured 2026-12-20: 9.1e-4, 3.4e-4, 2.45e-4, 2.40e-4 at dt = 2e-3 … 2.5e-4 s), "
        "four times the step's own error at the default dt (5.5e-5): for prescribed motions "
        "the default tolerance, not the integrator, limits the ANCF's tip there. Local "
        "orders (one dt to the next, the reference's error not removed): "
        + "; ".join(f"{m}: " + ", ".join(f"{x:.2f}" for x in _local_slopes(
            dt[dt["series"] == m]["dt [s]"], dt[dt["series"] == m]
            ["max |Δ tip| / peak vs finest [-]"])) for m in dict.fromkeys(dt["series"]))
        + ".",
        "",
        markdown_table(dt) if not dt.empty else "",
        "",
        "Frequency errors against the mesh, Table I hub: the ANCF against its elements (the "
        "fits above), the CMS against the element length of its brick grid (observed only: "
        "the CMS converges to the 3D solid, which differs from the Euler–Bernoulli equation "
        "by its Poisson and shear effects, and the clamped root face's strain singularity "
        "sets its rate, so no order against the equation can be claimed; the ν = 0 row shows "
        "the gap is mostly Poisson's):"
        if (mesh["series"] != "ANCF").any() else
        "Frequency errors against the mesh, Table I hub (the CMS against its mesh size in "
        "the full, non-coarse version only):",
        "",
        markdown_table(mesh),
        "",
        "AMM clamped basis against the number of modes (the frequency equation's hub modes "
        "as reference):",
        "",
        markdown_table(modes),
        "",
        "The AMM's tip history against its number of hub modes (the paper's bang-bang, Table "
        "I, 1 s, against the most modes; observed only: the torque steps excite every mode, "
        "and how fast their tip contributions fall depends on the hub inertia and the "
        "step's spectrum, so no a-priori rate is claimed). The tip converges much more "
        "slowly than the hub angle: **few modes are outside the AMM's validity range for "
        "the tip** (the paper's 2 modes leave it "
        + _pct(tip_modes, 2, "max |Δ tip| / peak [-]") + " off), not for the hub angle.",
        "",
        markdown_table(tip_modes) if not tip_modes.empty else "",
        "",
        SECTIONS[7] + ": poles and the endpoint zero",
        "",
        "`flm_exu.linearize(model, p, outputs=(\"hub_angle\", \"endpoint\"))` about rest, "
        "undamped (ζ = 0): the poles' |s|/2π against the frequency equation, and the "
        "non-collocated endpoint channel's real right-half-plane zero (Cannon & Schmitz "
        f"1984) against the independent FE's (section 2, {c['fe_elements']} elements; "
        "the zeros are the eigenvalues of the pencil with the torque's row and the "
        "endpoint's column removed). AMM with "
        f"{c['plant_amm_modes']} hub modes, ANCF 8 elements, CMS "
        + ("mesh 0.015 m (coarse)." if c.get("cms_frequency_settings") else "default mesh."),
        "",
        "![plants](validation_plants.png)",
        "",
        _table(plant_rows),
        "",
        markdown_table(plants),
        "",
        "The ANCF plant's endpoint zero against its number of elements (Table I), against "
        "the Hermite FE of the same mesh and the 100-element one. The plant itself is exact: "
        "the zero of its own M, K, b, c (the second-order pencil, as for the FE) is the "
        "same-mesh FE's to ~1e-9 at every mesh (the same bending element). "
        "python-control's `zeros` of the StateSpace `linearize` returns agrees with it to "
        "about 1e-6 at every mesh (68, 132, 260 states, axial modes up to ~1e6 rad/s, so "
        "‖A‖ ~ 1e12), now that the plant's first coordinate is the rigid rotation with its "
        "round-off stiffness removed; on the assembled coordinates the defective double "
        "pole at 0 had cost it up to 2e-4 of the zero at 16 elements.",
        "",
        markdown_table(ancf_zero, floatfmt=".7g"),
        "",
        SECTIONS[8],
        "",
        "Largest relative residual |W_in − (E_mech + E_diss)| / max |W_in| of each model over "
        "every run of this study (per run: `validation_energy.csv`).",
        "",
        "![energy](validation_energy.png)",
        "",
        _table(energy_rows),
        "",
        "## Runs",
        "",
        f"{len(run.cases)} cases ({run.distinct} distinct runs), {len(run.failures)} failed: "
        f"{len(expected)} as the study expects (`[[expected_failures]]` in "
        "studies/validation.toml: the linear models' spin-ups, sections 5 and 6)"
        + (f", {len(run.failures) - len(expected)} not" if len(run.failures) > len(expected)
           else "") + ".",
    ]
    if failures:
        lines += ["", "Failed cases:", ""] + failures
    lines += [""]
    write_text(out / "VALIDATION.md", "\n".join(lines))
    written.append("VALIDATION.md")
    return written
