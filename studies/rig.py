"""Report of the rig study: reports/RIG.md with its figures (PNG, PDF, CSV).

Called by the runner as ``report(study, run, out_dir, coarse)``; there are no cases: every run
is a Feedback run under the rig's own controller (:func:`flm_exu.rig.simulate_runs`), done
here. The steps:

1. the published and the identified parameters side by side, and a fresh identification
   (:func:`flm_exu.rig.identify`, on the fit runs of studies/rig.toml) against the
   shipped identified preset;
2. the open-loop frequencies of every model (hub free, hub clamped, with the joint's damping)
   against the maker's lumped model and the measured closed-loop ringing;
3. every LQG run in the maker's lumped model (published numbers) and in the three models with
   the published and the identified parameters; the error table; the cross-validation;
4. how the data show the signal chain (the strain filter), and what still differs.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from flm_exu import LinkParams, linearize, natural_frequencies, rig
from flm_exu.figures import fixed_layout, new_figure, save_figure, style
from flm_exu.rig import RigSetup
from flm_exu.rig.identification import IDENTIFIABLE, identify
from flm_exu.study import (markdown_table, record_timing, report_step, usable_cores, write_csv,
                           write_text)

DEG = 180.0 / math.pi
MODELS = ("amm", "cms", "ancf")
REPORT_MODELS = ()
#: the maker's model with its LQG reading the raw θ12 (its design's assumption)
MAKER_RAW = "maker (published, LQG reads raw θ12)"


def _config(study, coarse: bool) -> dict:
    d = study.definition
    return {**d["rig"], **(d.get("coarse", {}).get("rig", {}) if coarse else {})}


def _settings(study, model: str) -> dict:
    d = study.definition
    settings = dict(d.get("settings", {}).get(model, {}))
    for name in d.get("unchecked", {}).get(model, []):
        settings[name] = None
    return settings


def _save(fig, out: Path, name: str, frame: pd.DataFrame, **layout) -> str:
    fixed_layout(fig, **layout)
    save_figure(fig, out / name)
    write_csv(frame, out / f"{name}.csv", index=False, float_format="%.7g")
    return name


def _timed(label, fn, *args, **kwargs):
    report_step(label)
    t0 = time.perf_counter()
    value = fn(*args, **kwargs)
    record_timing(f"report: {label}", "report", time.perf_counter() - t0)
    return value


# ------------------------------------------------------------------------------ parameters
def _parameter_table(published: LinkParams, identified: LinkParams, fresh) -> pd.DataFrame:
    rows = []
    units = {"length": "m", "width": "m", "thickness": "m", "youngs_modulus": "Pa",
             "density": "kg/m^3", "hub_inertia": "kg m^2", "rotor_inertia": "kg m^2",
             "gear_ratio": "-", "payload_mass": "kg", "payload_inertia": "kg m^2",
             "payload_offset": "m", "friction_torque": "N m", "bearing_damping": "N m s/rad",
             "damping_ratio": "-"}
    for name, unit in units.items():
        a, b = getattr(published, name), getattr(identified, name)
        rows.append({"parameter": name, "unit": unit, "published": a, "identified": b,
                     "this run's fit": fresh.values.get(name, b) if fresh else b,
                     "source": ("identified (rig.identify)" if name in IDENTIFIABLE
                                and name in (fresh.names if fresh else ()) else
                                "published (the data's README)")})
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------- frequencies
def _first_pair(poles) -> tuple[float, float]:
    """(damped frequency [Hz], damping ratio) of the lowest oscillating pole pair."""
    poles = np.asarray(poles, complex)
    osc = poles[np.abs(poles.imag) > 1e-6]
    if not osc.size:
        return math.nan, math.nan
    s = osc[np.argmin(np.abs(osc))]
    return float(abs(s.imag) / (2 * math.pi)), float(-s.real / abs(s))


def _frequencies(study, c, variants: dict, measured) -> pd.DataFrame:
    rows = []
    for label, p in variants.items():
        clamped = p.replace(hub_inertia=float(c["clamped_hub_inertia"]))
        for model in MODELS:
            s = _settings(study, model) or None
            free = natural_frequencies(model, p, 1, None)[0]
            held = natural_frequencies(model, clamped, 1, None)[0]
            G = linearize(model, p, ("hub_angle",), s)
            f_d, zeta = _first_pair(G.poles())
            rows.append({"model": model, "parameters": label, "hub free [Hz]": free,
                         "hub clamped [Hz]": held, "with the joint's damping [Hz]": f_d,
                         "damping ratio [-]": zeta})
    import control as ct

    lumped = rig.maker.lumped_model()
    f_d, zeta = _first_pair(np.linalg.eigvals(lumped.A))
    v = rig.maker.PUBLISHED
    rows.append({"model": "maker (lumped)", "parameters": "published",
                 "hub free [Hz]": rig.maker.lumped_frequency(),
                 "hub clamped [Hz]": math.sqrt(v["lumped_stiffness"] / v["tip_inertia"])
                 / (2 * math.pi),
                 "with the joint's damping [Hz]": f_d, "damping ratio [-]": zeta})
    del ct
    freq = np.array([m.frequency for m in measured if math.isfinite(m.frequency)])
    damp = np.array([m.damping_ratio for m in measured if math.isfinite(m.frequency)])
    rows.append({"model": "measured (closed loop)", "parameters": f"{len(freq)} runs",
                 "hub free [Hz]": math.nan, "hub clamped [Hz]": math.nan,
                 "with the joint's damping [Hz]": float(freq.mean()),
                 "damping ratio [-]": float(damp.mean())})
    return pd.DataFrame(rows), float(freq.mean()), float(freq.std(ddof=1))


# -------------------------------------------------------------------------------- the runs
def _errors(label: str, results, runs) -> list[dict]:
    rows = []
    for result, run in zip(results, runs):
        c = rig.compare_run(result, run)
        rows.append({"run": run.name, "model": label, "valid": c.valid,
                     "rms θ11 [deg]": c.rms_hub, "rms θ12 [deg]": c.rms_deflection,
                     "peak θ11 [deg]": c.peak_hub, "peak θ12 [deg]": c.peak_deflection,
                     "ringing [Hz]": c.ringing_model, "measured ringing [Hz]": c.ringing_measured,
                     "damping ratio [-]": c.damping_model,
                     "measured damping ratio [-]": c.damping_measured,
                     "overshoot [%]": c.overshoot_model,
                     "measured overshoot [%]": c.overshoot_measured,
                     "θ12 vouched": "deflection_angle" in result.vouched,
                     "message": "" if result.success else result.message[:120]})
    return rows


#: every how many logged samples the history figures draw and their CSV holds (10 ms: the
#: controller's period; the 2 ms log would make each CSV 7 MB)
FIGURE_EVERY = 5


def _history_figure(runs, sets: dict, signal: str, out: Path, name: str, title: str) -> str:
    n = len(runs)
    k_ = slice(None, None, FIGURE_EVERY)
    cols = 2
    fig, axes = new_figure(math.ceil(n / cols), cols, figsize=(11, 2.1 * math.ceil(n / cols)),
                           squeeze=False)
    frames = []
    for k, run in enumerate(runs):
        ax = axes[k // cols][k % cols]
        ax.plot(run.t[k_], getattr(run, signal)[k_] * DEG, color="k", lw=1.6, label="measured")
        frames.append(pd.DataFrame({"run": run.name, "series": "measured", "t": run.t[k_],
                                    "value_deg": getattr(run, signal)[k_] * DEG}))
        for label, results in sets.items():
            r = results[k]
            kind = label.split()[0]
            st = style(kind) if kind in MODELS else {"color": "tab:gray", "linestyle": "--",
                                                     "label": label}
            st["label"] = label
            ax.plot(r.t[k_], getattr(r, signal)[k_] * DEG, lw=1.0, **st)
            frames.append(pd.DataFrame({"run": run.name, "series": label, "t": r.t[k_],
                                        "value_deg": getattr(r, signal)[k_] * DEG}))
        ax.set_title(run.name.replace("lqg_step_", ""), fontsize=9)
        ax.grid(alpha=0.3)
        if k == 0:
            ax.legend(fontsize=7, ncol=2)
    for k in range(n, len(axes) * cols):
        axes[k // cols][k % cols].set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title)
    # wide: one row per run and time, one column per series
    frame = (pd.concat(frames).pivot_table(index=["run", "t"], columns="series",
                                           values="value_deg", sort=False).reset_index())
    return _save(fig, out, name, frame, suptitle=True, hspace=0.55)


def _rms_figure(errors: pd.DataFrame, out: Path) -> str:
    fig, axes = new_figure(1, 2, figsize=(11, 3.6))
    frame = errors.pivot_table(index="run", columns="model", values=["rms θ11 [deg]",
                                                                     "rms θ12 [deg]"])
    for ax, what in zip(axes, ("rms θ11 [deg]", "rms θ12 [deg]")):
        table = frame[what]
        x = np.arange(len(table.index))
        width = 0.8 / len(table.columns)
        for j, model in enumerate(table.columns):
            ax.bar(x + j * width, table[model].values, width, label=model)
        ax.set_xticks(x + 0.4 - width / 2)
        ax.set_xticklabels([n.replace("lqg_step_", "") for n in table.index], rotation=60,
                           fontsize=7)
        ax.set_ylabel(what)
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize=7)
    flat = errors[["run", "model", "rms θ11 [deg]", "rms θ12 [deg]"]]
    return _save(fig, out, "rig_rms_errors", flat, bottom=1.2)


# ------------------------------------------------------------------------------- the chain
def _chain_rows(runs, controller, identified) -> pd.DataFrame:
    chains = {"raw θ12 (no filter)": RigSetup(deflection_filter=None),
              "filtered θ12 logged, controller reads raw": RigSetup(controller_reads="raw"),
              "filtered θ12 logged and read (the default)": RigSetup()}
    rows = []
    for label, setup in chains.items():
        for model, params in (("maker", "quanser_2dsfl_stage1"), ("amm", identified)):
            results = rig.simulate_runs(model, runs, controller, params=params, setup=setup)
            c = [rig.compare_run(r, run) for r, run in zip(results, runs)]
            rows.append({"signal chain": label, "model": model if model == "maker" else
                         "amm (identified)",
                         "mean rms θ11 [deg]": np.mean([x.rms_hub for x in c]),
                         "mean rms θ12 [deg]": np.mean([x.rms_deflection for x in c]),
                         "mean ringing [Hz]": np.nanmean([x.ringing_model for x in c])})
    return pd.DataFrame(rows)


def _evidence(runs, sets, study, identified) -> dict:
    """Numbers the report's text quotes, computed here from the data and the runs."""
    from flm_exu.checks import stiffening

    step = 2 * math.pi / 409600
    still = []
    for run in runs:
        moving = np.flatnonzero(np.diff(run.reference) != 0.0)
        if not len(moving):
            continue
        late = run.t >= run.t[moving[-1] + 1] + 1.0
        counts = np.round(run.hub_angle[late] / step).astype(int)
        change = np.flatnonzero(np.diff(counts) != 0)
        edges = np.concatenate([[-1], change, [len(counts) - 1]])
        still.append(float(np.max(np.diff(edges)) * run.sample_time))
    offsets = [abs(r.hub_angle[-1] - r.reference[-1]) * DEG for r in runs]
    wn, zeta = 2 * math.pi * 2.0, 0.9
    cms_first = max(stiffening.first_order(identified, r.t, r.result.hub_rate)
                    for r in sets["cms (identified)"])
    amm = sets["amm (identified)"]
    pairs = [rig.compare_run(r, run) for r, run in zip(amm, runs)]
    missed = [c.overshoot_measured for c in pairs
              if c.overshoot_model == 0.0 and c.overshoot_measured > 0.0]
    amm_stiffening = [r.result.stats.get("stiffening_error", math.nan) for r in amm]
    return {"still_median": float(np.median(still)), "still_max": float(np.max(still)),
            "offset_max": float(np.max(offsets)), "lag": 2 * zeta / wn,
            "cms_first_order": float(cms_first), "overshoot_zero": len(missed),
            "overshoot_missed": (min(missed), max(missed)) if missed else (math.nan, math.nan),
            "amm_stiffening": float(np.nanmax(amm_stiffening))
            if np.any(np.isfinite(amm_stiffening)) else math.nan}


def _vouched_text(errors) -> str:
    """Which models' θ12 the checks vouch for, run by run (``RigResult.vouched``)."""
    checked = errors[~errors.model.str.startswith("maker")]
    counts = checked.groupby("model", sort=True)["θ12 vouched"].agg(["sum", "count"])
    parts = [f"{label} {int(row['sum'])} of {int(row['count'])}"
             for label, row in counts.iterrows()]
    return ("θ12 is vouched for by the models' own checks (`RigResult.vouched`; column "
            "`θ12 vouched`) on: " + ", ".join(parts) + " runs. The AMM's and the ANCF's "
            "come with their companions' estimate of the root strain (modes, mesh); the "
            "run at rest has a tip too small for any estimate; the CMS's θ12 is its solid's "
            "strain at the clamp, which no check estimates (`r.check(\"deflection_angle\")` "
            "refuses it): its θ12 errors below are shown, not vouched for. The maker's "
            "lumped model has no checks.")


def report(study, run, out: Path, coarse: bool = False) -> list[str]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    c = _config(study, coarse)
    written = []
    folder = rig.QUANSER_2DSFL
    runs = rig.load_runs(folder / c["runs"])
    controller = rig.load_controller(folder / c["controller"], c["controller_block"])
    by_name = {r.name: r for r in runs}
    chain = [runs[i] for i in rig.chain_order(runs)]
    fit_runs = [by_name[n] for n in c["fit_runs"]]
    validation = [by_name[n] for n in c["validation_runs"]]
    published = LinkParams.from_preset(c["published"])
    identified = LinkParams.from_preset(c["identified"])

    # 1. identification
    fresh = _timed(f"identify on {len(fit_runs)} runs ({c['identify_model']}, "
                   f"{c['starts']} starts)", identify, c["identify_model"], fit_runs,
                   controller, parameters=tuple(c["parameters"]),
                   params=published.replace(**c.get("start", {})), recording=runs,
                   setup=RigSetup.from_preset(c["published"]),
                   settings=_settings(study, c["identify_model"]) or None,
                   starts=int(c["starts"]), seed=int(c["seed"]),
                   max_evaluations=int(c["max_evaluations"]),
                   jobs=max(1, min(int(c["starts"]), usable_cores())))
    params_frame = _parameter_table(published, identified, fresh)
    write_csv(params_frame, out / "rig_parameters.csv", index=False)
    fit_frame = pd.DataFrame(fresh.table())
    fit_frame["shipped preset"] = [getattr(identified, n) for n in fresh.names]
    write_csv(fit_frame, out / "rig_identification.csv", index=False)
    starts_frame = pd.DataFrame([{"start": i + 1, "cost": s["cost"],
                                  "evaluations": s["evaluations"],
                                  **{f"{k} from": v for k, v in s["x0"].items()},
                                  **{f"{k} to": v for k, v in s["values"].items()}}
                                 for i, s in enumerate(fresh.starts)])
    write_csv(starts_frame, out / "rig_identification_starts.csv", index=False)

    # 2. frequencies
    measured = [rig.measured_ringing(r) for r in runs]
    freq_frame, f_meas, f_sd = _timed("open-loop frequencies", _frequencies, study, c,
                                      {"published": published, "identified": identified},
                                      measured)
    write_csv(freq_frame, out / "rig_frequencies.csv", index=False)

    # 3. every run: maker, and the three models with both parameter sets
    sets, rows = {}, []
    sets["maker (published)"] = _timed("maker's lumped model", rig.simulate_runs, "maker",
                                       runs, controller, params=c["published"])
    rows += _errors("maker (published)", sets["maker (published)"], runs)
    # its best case: the LQG reads the raw θ12 its design assumed (the log still filtered)
    sets[MAKER_RAW] = rig.simulate_runs("maker", runs, controller, params=c["published"],
                                        setup=RigSetup(controller_reads="raw"))
    rows += _errors(MAKER_RAW, sets[MAKER_RAW], runs)
    for model in MODELS:
        for label, p in (("published", published), ("identified", identified)):
            key = f"{model} ({label})"
            sets[key] = _timed(f"{key}, {len(runs)} runs", rig.simulate_runs, model, runs,
                               controller, params=p, settings=_settings(study, model) or None,
                               setup=RigSetup.from_preset(c["identified"]))
            rows += _errors(key, sets[key], runs)
    errors = pd.DataFrame(rows)
    write_csv(errors, out / "rig_errors.csv", index=False)
    shown = {k: v for k, v in sets.items() if "identified" in k or k == MAKER_RAW}
    written.append(_timed("figure rig_hub_angle", _history_figure, runs, shown, "hub_angle",
                          out, "rig_hub_angle", "hub angle θ11 [deg]: measured and models"))
    written.append(_timed("figure rig_deflection_angle", _history_figure, runs, shown,
                          "deflection_angle", out, "rig_deflection_angle",
                          "deflection angle θ12 [deg] (as logged): measured and models"))
    written.append(_rms_figure(errors, out))

    # cross-validation: the validation runs' rows
    names = set(r.name for r in validation)
    cv = (errors[errors.run.isin(names)]
          .groupby("model")[["rms θ11 [deg]", "rms θ12 [deg]"]].mean().reset_index())
    write_csv(cv, out / "rig_cross_validation.csv", index=False)
    goal = study.definition.get("targets", {"ringing": 0.05, "deflection": 0.5, "hub": 1.0})
    targets = []
    for baseline in (MAKER_RAW, "maker (published)"):
        maker_cv = cv[cv.model == baseline].iloc[0]
        for model in MODELS:
            row = cv[cv.model == f"{model} (identified)"].iloc[0]
            mine = errors[(errors.model == f"{model} (identified)")]
            ring = np.abs(mine["ringing [Hz]"] / mine["measured ringing [Hz]"] - 1)
            ring_cv = float(np.nanmax(ring[mine.run.isin(names)]))
            targets.append({
                "model": model, "against": baseline,
                "θ12 rms / maker [-]": row["rms θ12 [deg]"] / maker_cv["rms θ12 [deg]"],
                f"θ12 met (<= {goal['deflection']:g})": bool(
                    row["rms θ12 [deg]"] <= goal["deflection"] * maker_cv["rms θ12 [deg]"]),
                "θ11 rms / maker [-]": row["rms θ11 [deg]"] / maker_cv["rms θ11 [deg]"],
                f"θ11 met (<= {goal['hub']:g})": bool(
                    row["rms θ11 [deg]"] <= goal["hub"] * maker_cv["rms θ11 [deg]"]),
                "worst ringing error, predicted runs [-]": ring_cv,
                "worst ringing error, all runs [-]": float(np.nanmax(ring)),
                f"ringing met (<= {goal['ringing']:g})": bool(
                    np.nanmax(ring) <= goal["ringing"])})
    targets = pd.DataFrame(targets)
    write_csv(targets, out / "rig_targets.csv", index=False)

    # 4. the signal chain: the variants with the identified model, and which deflection
    # signal the controller reads, by the fit's cost with each (same start, one start each)
    chain_frame = _timed("signal chain variants", _chain_rows, runs, controller, identified)
    write_csv(chain_frame, out / "rig_signal_chain.csv", index=False)
    reads = {}
    for choice in ("logged", "raw"):
        reads[choice] = _timed(f"identify with the controller reading the {choice} θ12",
                               identify, c["identify_model"], fit_runs, controller,
                               parameters=tuple(c["parameters"]),
                               params=published.replace(**c.get("start", {})),
                               recording=runs, setup=RigSetup(controller_reads=choice),
                               settings=_settings(study, c["identify_model"]) or None,
                               starts=1, max_evaluations=int(c["max_evaluations"]))
    reads_frame = pd.DataFrame([{"the controller reads": f"the {k} θ12", "fit cost": v.cost,
                                 **v.values} for k, v in reads.items()])
    write_csv(reads_frame, out / "rig_controller_input.csv", index=False)

    # the means leave out the run at rest (0deg_run01: no step, every model's error ~0)
    moving = errors[errors.run.map(lambda n: np.ptp(by_name[n].reference) > 0)]
    summary = (moving.groupby("model")[["rms θ11 [deg]", "rms θ12 [deg]", "ringing [Hz]",
                                        "damping ratio [-]", "overshoot [%]"]]
               .mean().reset_index())
    evidence = _evidence(runs, sets, study, identified)
    invalid = errors[~errors.valid]
    text = _markdown(c, params_frame, fit_frame, starts_frame, fresh, freq_frame, f_meas, f_sd,
                     summary, errors, cv, targets, chain_frame, invalid, chain, reads_frame,
                     evidence, coarse, written, [r.frequency for r in measured])
    write_text(out / "RIG.md", text)
    return written + ["RIG.md"]


def _markdown(c, params_frame, fit_frame, starts_frame, fresh, freq_frame, f_meas, f_sd,
              summary, errors, cv, targets, chain_frame, invalid, chain, reads_frame,
              evidence, coarse, figures, measured_frequencies) -> str:
    costs = dict(zip(reads_frame["the controller reads"], reads_frame["fit cost"]))
    logged_cost, raw_cost = costs["the logged θ12"], costs["the raw θ12"]
    met = targets[targets.against == "maker (published)"]
    best = targets[targets.against == MAKER_RAW]
    d12 = [k for k in targets.columns if k.startswith("θ12 met")][0]
    d11 = [k for k in targets.columns if k.startswith("θ11 met")][0]
    ringing_met = [k for k in targets.columns if k.startswith("ringing met")][0]
    failed = [i + 1 for i, s in enumerate(fresh.starts) if s["evaluations"] <= 2]
    f_range = float(np.nanmax(measured_frequencies) - np.nanmin(measured_frequencies))
    ident = summary[summary.model == "amm (identified)"].iloc[0]
    meas_zeta = errors[errors.model == "amm (identified)"]["measured damping ratio [-]"]
    fit_runs = ", ".join(n.replace("lqg_step_", "") for n in c["fit_runs"])
    val_runs = ", ".join(n.replace("lqg_step_", "") for n in c["validation_runs"])
    not_pinned = [r for r in fresh.table() if not r["pinned"]]
    lines = [
        "# The Quanser flexible link, measured, against the models",
        "",
        *(["**Coarse run** (`--coarse`, for CI): the fit has fewer starts and evaluations;",
           "its numbers are not the report's.", ""] if coarse else []),
        "Stage 1 of a Quanser 2-DOF Serial Flexible Link (stage 2 locked at the tip of strip 1)",
        "under the maker's discrete LQG: ten consecutive 4 s runs at 500 Hz, shipped with the",
        "package (`flm_exu/rig/data/quanser_2dsfl`, MIT licence). Every run is simulated as the",
        "rig ran it (`flm_exu.rig.simulate_runs`): the LQG block at 10 ms on the model's",
        "signals through the rig's sensor chain, its current command clipped at 0.6 A, each run",
        "from its measured state, the block's unlogged state replayed along the recording",
        f"(order: {', '.join(r.name.replace('lqg_step_', '') for r in chain)}).",
        "",
        "## Parameters: published and identified",
        "",
        "The published numbers are the maker's (the data's README); how each is read (which",
        "axis the CAD inertia is about, where the tip body's centre lies) is written in the",
        "preset `quanser_2dsfl_stage1.toml`. What no data sheet gives was identified",
        f"(`flm_exu.rig.identify`, {c['identify_model']}, {c['starts']} starts) on the runs "
        f"{fit_runs}.",
        "",
        markdown_table(params_frame),
        "",
        "### The fit",
        "",
        "Standard errors from the Jacobian assume independent residuals; samples of one run",
        "are not independent, so the intervals are lower bounds on the uncertainty. The",
        "starts (multi-modal cost: friction) and where they ended:",
        "",
        markdown_table(fit_frame),
        "",
        markdown_table(starts_frame),
        "",
        ("Every parameter is pinned down by the data by the package's criteria (95 % "
         "interval within a factor of 2, no correlation beyond 0.95, no bound, the starts of "
         "about the best cost agree)." if not not_pinned else
         "Not pinned down: " + "; ".join(f"{r['parameter']} ({r['why_not']})"
                                         for r in not_pinned) + "."),
        ("Starts " + ", ".join(map(str, failed)) + " failed at once (the loop is unstable "
         "there: every run's cost is the failure's; least squares finds no slope and stops). "
         if failed else "")
        + "A start that stops at a higher cost found another local minimum: the friction "
        "and the structural damping trade against each other.",
        "",
        "## Open-loop frequencies against the measured ringing",
        "",
        f"The rig rings at {f_meas:.3f} Hz (mean of the runs' ringing from 1 s after the",
        f"reference stops; sample standard deviation {f_sd:.3f} Hz, range {f_range:.3f} Hz),",
        "barely damped, while its hub sticks in the drive's friction: in that part of each",
        f"step run the encoder holds one count for up to {evidence['still_max']:.2f} s",
        f"(median of the runs' longest {evidence['still_median']:.2f} s) between slips. So",
        "the ringing is close to the link's frequency with the hub clamped.",
        "",
        "Columns: the first flexible mode's undamped frequency with the hub free and with",
        "the hub clamped (J_h → 1e4 kg m²); the damped frequency and damping ratio of the",
        "lowest oscillating pole pair of the linear plant with the joint's viscous damping",
        "(bearing damping, and structural damping where given); for the rig, its",
        "closed-loop ringing (mean) and damping.",
        "",
        markdown_table(freq_frame),
        "",
        "## Every run: errors",
        "",
        "Mean over the nine step runs (the run at rest, 0deg_run01, left out; the full table:",
        "`rig_errors.csv`). Damping ratio and overshoot: the model's, to hold against the",
        "measured in the table below.",
        "",
        markdown_table(summary),
        "",
        *[f"![{name}]({name}.png)" for name in figures],
        "",
        (("Every model run passed its checks. The CMS runs' stiffening check was replaced by "
          f"its first-order estimate (studies/rig.toml `[unchecked]`): at most "
          f"{evidence['cms_first_order']:.3g} against its bound 0.1, where the estimate "
          "measured 0.8-5.5 times the companions' error on the AMM; the AMM's own "
          "stiffening check, on the same linear kinematics, ran on every run and found "
          f"at most {evidence['amm_stiffening']:.3g}.") if invalid.empty else
         "Runs a model does not vouch for: " + "; ".join(
             f"{r.model} {r.run}: {r.message}" for r in invalid.itertuples()) + "."),
        "",
        _vouched_text(errors),
        "",
        markdown_table(errors.drop(columns=["message"])),
        "",
        "## Cross-validation",
        "",
        f"Fitted on {fit_runs}; predicted without refitting: {val_runs}. Mean RMS errors on",
        "the predicted runs:",
        "",
        markdown_table(cv),
        "",
        "The targets (studies/rig.toml `[targets]`): with the identified parameters, in",
        "closed loop, every model within 5 % of the measured ringing frequency; on the",
        "predicted runs, θ12's RMS error at most half and θ11's at most that of the maker's",
        "lumped model with its published numbers. Two baselines: (b) the maker's model in",
        "its most favourable chain (its LQG reads the raw θ12 its design assumed; the log is",
        "filtered), and (a) in the chain the data support (the LQG reads the filtered θ12:",
        "the maker's model then rings unstably). The ringing is shown on the predicted runs",
        "(out of sample) and on all ten (the tip inertia was fitted to the fit runs' ringing).",
        "",
        markdown_table(targets),
        "",
        (f"Against (b) the θ12 target is "
         f"{'met' if best[d12].all() else '**not met**'}: the models' θ12 error is "
         f"{best['θ12 rms / maker [-]'].min():.2f}-{best['θ12 rms / maker [-]'].max():.2f} of "
         "that model's, which, with the filter on its output, follows the logged θ12's "
         "transient closely although it rings at the wrong frequency; θ11 "
         f"{'meets its target' if best[d11].all() else 'does not'} "
         f"({best['θ11 rms / maker [-]'].max():.2f} at most). Against (a) "
         f"{'every model meets both' if met[d12].all() and met[d11].all() else 'not all meet'}"
         f" (θ12 at {met['θ12 rms / maker [-]'].max():.2f} or less, θ11 at "
         f"{met['θ11 rms / maker [-]'].max():.2f}). The ringing target is "
         f"{'met by every model' if best[ringing_met].all() else 'not met by every model'}."),
        "",
        "## The signal chain, from the data",
        "",
        "- θ11 is logged as raw encoder counts (every value a multiple of 2π/409600).",
        "- θ̇11 is the README's 40 Hz, ζ = 0.9 filtered derivative of θ11; θ̇12 is the plain",
        "  derivative of the logged θ12 (tests/test_rig_data.py). The LQG reads neither rate.",
        "- The logged θ12 is the strain angle *after* the README's 2 Hz, ζ = 0.9 filter: a",
        "  derivative through that filter would differ from the plain derivative of a raw θ12",
        "  by 90-114 % (tests/test_rig_data.py), and every model's θ12 lags the logged one by",
        f"  the filter's low-frequency delay 2ζ/ωₙ = {evidence['lag']:.3f} s unless it passes",
        "  the filter. Passing it halves the maker's model's θ12 error (the table below; also",
        "  tests/test_rig_simulate.py).",
        "- Whether the LQG reads the filtered or the raw θ12: identified both ways on the AMM",
        f"  from the same single start, the fit's cost is {logged_cost:.3g} with the filtered",
        f"  θ12 and {raw_cost:.3g} with the raw one (the best of the main fit's starts reached "
        f"{fresh.cost:.3g})"
        + (", so the default chain feeds the controller the filtered θ12." if
           logged_cost < raw_cost else
           "; the default chain (the filtered θ12) is then not the one the data prefer."),
        "  The maker's model, whose LQG was designed without the filter, rings unstably",
        "  (ζ < 0) in that chain: the real rig's loop sits near that edge, and its friction",
        "  holds it in a limit cycle in some runs.",
        "",
        markdown_table(reads_frame),
        "",
        markdown_table(chain_frame),
        "",
        "## What still differs, and why we think so",
        "",
        "- The hub angle's steady state after each step: friction stops the hub off the",
        f"  reference by up to {evidence['offset_max']:.2f}° on the rig, and where it stops",
        "  depends on the stick-slip history, which a Coulomb model reproduces only on average.",
        "- The ringing's damping: the identified models damp it with ζ ≈ "
        f"{ident['damping ratio [-]']:.3f}",
        f"  (mean), the rig with {float(np.nanmean(meas_zeta)):.3f}; and the hub's overshoot:",
        f"  the AMM shows none on {evidence['overshoot_zero']} step runs where the rig",
        f"  overshoots by {evidence['overshoot_missed'][0]:.1f}-"
        f"{evidence['overshoot_missed'][1]:.1f} %. Both point at the same missing",
        "  loss-and-compliance at the joints (below).",
        "- The structural damping identified (ζ₁ ≈ 0.11) is far above a steel strip's; it",
        "  stands for losses the models lack: the locked stage 2 is held by its own harmonic",
        "  drive, whose compliance and friction dissipate, and the clamp. As stiffness-",
        "  proportional damping it overdamps the higher modes (the CMS's 4-mode stiffening",
        "  companions then need a 6 µs step: that check is replaced by its first-order",
        "  estimate in this study, see studies/rig.toml).",
        "- The CMS solid is a plate at the root (a 76 mm wide strip): it reads θ12 4.7 % high",
        "  under a static tip load (tests/test_rig_outputs.py) and rings 1-2 % above the beams",
        "  (the table of frequencies); its higher modes lie 5-7 % above the beams' for the",
        "  same reason (tests/test_payload_offset.py).",
        "- The maker's lumped model rings at 2.3-2.5 Hz (its Ks = 3EI/L holds for a point load,",
        "  not for a tip body that turns); the continuum models put the frequency at the",
        "  measured one once the tip body's inertia is identified.",
        "",
    ]
    return "\n".join(lines)
