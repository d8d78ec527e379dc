"""The report's own figures (the effect tests, the refits, the added effect's estimate over time), their
captions, and which figures each worker process draws (``FIGURE_PARTS``, ``figure_part``); the residual
figures are diagnosis/residuals.py's, the drift figure diagnosis/drift.py's."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from factors.effects import get_effect

from .. import timebase
from ..sensors import AIDING_SENSORS
from .figures import log_axis, pyplot, save_figure
from .outcome import Diagnosis, read_variations
from .residuals import RESIDUAL_FIGURES
from .residuals import figures as residual_figures
from .words import fmt_num, fmt_pm


# ------------------------------------------------------------------------------ figures of the tests
def _style(t) -> tuple[str, str, str]:
    """(colour, hatch, legend group) of a candidate in the test figures."""
    if t.error is not None and t.diverged:
        return "white", "//", "refit diverged: stopped early"
    if t.error is not None:
        return "white", "", "refit failed"
    if getattr(t, "absorbed_by", None):
        return "#f2a7a0", "", "↳ absorbs the same misfit as the one it is under"
    if t.recommended:
        return "tab:red", "", "recommended"
    if t.finding:
        return "tab:orange", "", "significant, not recommended"
    if not t.observable:
        return "0.82", "//", "unobservable"
    if t.diverged:
        return "0.6", "xx", "refit diverged: not evidence"
    return "tab:blue", "", "not significant"


def _legend(ax, tests, extra=()):
    """The bar styles that occur, above the axes (never over a bar)."""
    from matplotlib.patches import Patch

    seen = {}
    for t in tests:
        col, hatch, lab = _style(t)
        seen.setdefault(lab, Patch(facecolor=col, hatch=hatch, edgecolor="0.3", label=lab))
    ax.legend(handles=list(extra) + list(seen.values()), fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.01),
              ncol=3, framealpha=0.9)


def _names(tests):
    return [("   ↳ " if getattr(t, "absorbed_by", None) else "") + t.name for t in tests]


def effect_figure(d: Diagnosis, path: Path) -> None:
    """−log10 p of every candidate's Wald test on a log axis (no cap), the per-test threshold drawn,
    and what each test means (recommended, absorbed, diverged, unobservable) in the bar's style."""
    plt = pyplot()
    tests = d.candidates.tests
    thr = -math.log10(d.candidates.threshold)
    floor = 0.1
    fig, ax = plt.subplots(figsize=(9, 0.42 * len(tests) + 2.3))
    y = np.arange(len(tests))[::-1]
    vals = [(-t.log10_p if t.log10_p is not None and np.isfinite(t.log10_p) else float("nan")) for t in tests]
    shown = [max(v, floor) if np.isfinite(v) else floor for v in vals]
    for yi, t, v, sv in zip(y, tests, vals, shown):
        col, hatch, _ = _style(t)
        ax.barh(yi, sv, color=col, hatch=hatch, edgecolor="0.3", lw=0.5)
        txt = ("refit stopped early (diverged)" if t.error is not None and t.diverged else
               "refit failed" if t.error is not None else "–" if not np.isfinite(v) else
               f"< {floor:g}" if v < floor else f"{v:,.0f}" if v >= 100 else f"{v:.3g}")
        if t.error is None and not t.observable:
            txt += "  (unobservable: never a finding)"
        elif t.diverged and t.error is None:
            txt += "  (diverged: not evidence)"
        ax.text(sv * 1.08, yi, txt, va="center", fontsize=7)
    ax.set_xscale("log")
    top = max(max(shown), thr)
    ax.set_xlim(floor, top * 15)
    ax.axvline(thr, color="k", ls="--", lw=0.9)
    ax.text(thr * 1.05, y[0] + 0.55, f"threshold p = {d.candidates.threshold:.1g}\n(α = {d.candidates.alpha:g}, "
            f"Bonferroni)", fontsize=7, va="bottom")
    ax.set_yticks(y)
    ax.set_yticklabels(_names(tests), fontsize=8)
    ax.set_ylim(-0.7, len(tests) - 0.3 + 0.8)
    ax.set_xlabel("−log10 p of the Wald test of the refit's estimate against nominal (log axis; < 0.1 drawn at 0.1)")
    ax.grid(axis="x", alpha=0.3)
    _legend(ax, tests)
    ax.set_title("Which candidate effects does the data want? (significance of each refit's estimate)", fontsize=10,
                 pad=38)
    save_figure(fig, path)


def refit_figure(d: Diagnosis, path: Path) -> None:
    """The ungated χ²/dof of every refit against the model's and the band a correct model gives,
    annotated with the predictive gain (out of sample)."""
    plt = pyplot()
    c = d.candidates
    tests = c.tests
    fig, ax = plt.subplots(figsize=(9.5, 0.42 * len(tests) + 2.6))
    y = np.arange(len(tests))[::-1]
    base = c.base.chi2_per_dof_ungated
    vals = [t.chi2_per_dof_ungated if np.isfinite(t.chi2_per_dof_ungated) else float("nan") for t in tests]
    ok = [v for v in vals if np.isfinite(v)] + [base, c.band[0], c.band[1]]
    lo, hi = min(ok) / 1.15, max(ok) * 1.6
    log = hi / lo > 4
    left = lo if log else 0.0
    ax.axvspan(c.band[0], c.band[1], color="tab:green", alpha=0.25, lw=0, zorder=0,  # behind the bars
               label=f"band a correct model gives ({c.band[0]:.2f}–{c.band[1]:.2f})")
    for edge in c.band:  # its edges over them, so that a bar's end reads against the band
        ax.axvline(edge, color="tab:green", lw=1.0, zorder=3)
    ax.axvline(base, color="k", lw=1.0, ls="--", zorder=3, label=f"the model without any candidate: {base:.3f}")
    for yi, t, v in zip(y, tests, vals):
        col, hatch, _ = _style(t)
        if not np.isfinite(v):
            ax.text(left * 1.05 if log else 0.02, yi, "refit failed", va="center", fontsize=7)
            continue
        ax.barh(yi, v - left, left=left, color=col, hatch=hatch, edgecolor="0.3", lw=0.5)
        g = t.predictive_gain
        gain = "" if not np.isfinite(g) else f"   gain {g:+,.0f}" + (
            f" (2nd half {t.predictive_gain_late:+,.0f})" if np.isfinite(t.predictive_gain_late) else "")
        ax.text(v * (1.03 if log else 1.0) + (0 if log else 0.01 * hi), yi, f"{v:.3f}{gain}", va="center", fontsize=7,
                zorder=4, bbox=dict(facecolor="white", edgecolor="none", alpha=0.75, pad=0.5))
    ax.set_xlim(left, hi * (1.7 if log else 1.35))
    if log:
        log_axis(ax, "x", left, hi * 1.7)
    ax.set_yticks(y)
    ax.set_yticklabels(_names(tests), fontsize=8)
    ax.set_xlabel("ungated χ²/dof of the refit's innovations, the effect added" + (" (log axis)" if log else "")
                  + "\ngain: predictive gain, all data (second half); > 0: the refit predicts the data better")
    ax.grid(axis="x", alpha=0.3)
    _legend(ax, tests, extra=ax.get_legend_handles_labels()[0])
    ax.set_title("Which refit explains the data? (χ²/dof after adding each candidate)", fontsize=10, pad=48)
    save_figure(fig, path)


def estimate_figure(d: Diagnosis, path: Path) -> None:
    """The added parameter's estimate over time with its ±1σ and ±3σ bands and its truth when known,
    the axis scaled to the converged estimate and its band (the prior's early transient is clipped and
    said so)."""
    plt = pyplot()
    name = d.after_name
    e = get_effect(name)
    res = d.after.result
    t = timebase.seconds(res.t_ns, res)
    n = e.dim
    unit = e.units or "dimensionless"
    truth = None if d.truth is None or name not in d.truth else np.asarray(d.truth[name], dtype=float)
    fig, axes = plt.subplots(n, 1, figsize=(8.5, 1.9 * n + 1.2), sharex=True, squeeze=False)
    for i in range(n):
        ax = axes[i, 0]
        v = np.asarray(res.effects[name][:, i], dtype=float)
        s = np.asarray(res.effect_sigmas[name][:, i], dtype=float)
        ax.fill_between(t, v - 3 * s, v + 3 * s, color="tab:blue", alpha=0.12, lw=0, label="±3σ")
        ax.fill_between(t, v - s, v + s, color="tab:blue", alpha=0.3, lw=0, label="±1σ")
        ax.plot(t, v, color="tab:blue", lw=1.2, label="estimate")
        s_end = float(s[-1]) if np.isfinite(s[-1]) and s[-1] > 0 else float(np.nanmax(np.abs(v)) or 1.0)
        conv = np.flatnonzero(s <= 4.0 * s_end)
        k0 = int(conv[0]) if conv.size else 0
        lo = float(np.min(v[k0:] - 3 * s[k0:]))
        hi = float(np.max(v[k0:] + 3 * s[k0:]))
        if truth is not None:
            ax.axhline(truth[i], color="k", ls="--", lw=1.0, label="truth")
            lo, hi = min(lo, truth[i]), max(hi, truth[i])
        nominal = float(e.nominal_value(d.model.nominal)[i])
        pad = 0.08 * (hi - lo if hi > lo else abs(hi) + 1e-12)
        lo, hi = lo - pad, hi + pad
        if lo <= nominal <= hi:
            ax.axhline(nominal, color="0.4", ls=":", lw=1.0, label="nominal")
        ax.set_ylim(lo, hi)
        if k0 > 0:
            ax.axvspan(t[0], t[k0], color="0.85", lw=0, zorder=0)
            ax.text(t[k0], lo, f" σ > 4× its final value before {t[k0]:.1f} s (clipped)", fontsize=7, va="bottom",
                    color="0.2", bbox=dict(facecolor="white", edgecolor="none", alpha=0.8, pad=1))
        if unit and " " not in unit and "/" not in unit and unit != "dimensionless":
            from matplotlib.ticker import EngFormatter

            ax.yaxis.set_major_formatter(EngFormatter(unit=unit))
        txt = f"final {fmt_pm(v[-1], s[-1])} {unit} (±1σ)"
        if truth is not None:
            txt += f"; truth {fmt_num(truth[i], s[-1])} ({(v[-1] - truth[i]) / s[-1]:+.1f}σ)"
        if not lo <= nominal <= hi:
            txt += f"; nominal {nominal:g} {unit} off the axis"
        ax.set_title(f"{e.params[i]}: {txt}", fontsize=8, loc="left")
        ax.set_ylabel(f"{e.params[i]} [{unit}]", fontsize=8)
        ax.grid(alpha=0.3)
        if i == 0:
            ax.legend(fontsize=7, loc="upper right", ncol=5)
    axes[-1, 0].set_xlabel(timebase.label(res))
    fig.suptitle(f"Does the added {name} settle{' on the truth' if truth is not None else ''}? "
                 "Its estimate over time", fontsize=10)
    save_figure(fig, path)


# ------------------------------------------------------------------------------ captions
def captions(d: Diagnosis, js: dict) -> dict[str, str]:
    """One caption per figure: the question it answers and how to read it."""
    c = d.candidates
    after = js.get("after", {}).get("added")
    row_has = [n for n in ("time_offset", "rolling_shutter") if n in c.refits]
    row = ("Time offset or rolling shutter? The apparent time offset τ = −Σ(r·v)/Σ|v|² per band of image rows "
           "(r the camera residual, v the feature's image velocity), ±1 standard error (landmark-clustered). A time offset t_d gives r ≈ −v·t_d, the same τ at "
           "every row; a rolling shutter t_r gives r ≈ −v·(row/H)·t_r, a τ rising from 0 at the top row to t_r at the "
           "bottom. The triangulation of each landmark absorbs most of either (τ is a fraction of the true offset), "
           "and more at the top and bottom rows where tracks are short, so the shape of the model's own curve "
           "does not tell the two apart.")
    if row_has:
        row += (" Read the refits: " + " and ".join(f"+{n}" for n in row_has) + " are the fits with that effect "
                "added. The effect whose refit leaves a flat line at 0 is the one in the data; what is left after "
                "adding a time offset is the part only a rolling shutter produces (a line rising with the row), what "
                "is left after adding a rolling shutter when the data have a time offset is a line falling with the "
                "row (it over-corrects the bottom and under-corrects the top).")
    fits = "before (the model) and after (+" + after + ")" if after else "the model"
    out = {
        "effect_tests": (f"Which candidates does the data want? −log10 p of each refit's Wald test against the nominal "
                         f"value, on a log axis (not capped); dashed: the per-test threshold p = {c.threshold:.1g} "
                         f"(family-wise α = {c.alpha:g}, Bonferroni over {len(c.tests)}). A long bar is significance, "
                         "not explanation: diverged refits (hatched ×) have large statistics that mean nothing, and "
                         "the findings indented under another (↳, light red) absorb the same misfit as it: its refit "
                         "removes at least half of what theirs explain of the model's residual, and explains the data "
                         "better."),
        "refits": ("Which refit explains the data? The ungated χ²/dof of the model with each candidate added; "
                   "dashed: the model without any; green: the band a correct model gives. The numbers are the "
                   "predictive gain (base minus refit −2 log-likelihood of the one-step-ahead innovations, > 0: the "
                   "refit predicts better; all data and second half). Only a refit inside the band (or below it: the misfit gone, the σ measured with it in) explains the data; "
                   "one that moves χ²/dof but stays outside explains part of the misfit."),
        "estimate": ((f"Does the added {after} settle, and on the truth? " if d.truth and after in d.truth else
                      f"Does the added {after} settle? (No truth is known for this data set.) ")
                     + "Its estimate over time with ±1σ (dark) and ±3σ (light) bands"
                     + (", truth dashed" if d.truth and after in d.truth else "")
                     + "; the axis is scaled to the part where σ is within 4× its final value (the steps before, if "
                     "any, are shaded and clipped).") if after else "",
        "drift": ("Constant or drifting? Each tested effect's estimate ±1σ over time, held as a constant (blue), "
                  "as a linear drift (green) and as the best random walk (orange)"
                  + (", truth dashed" if read_variations(d.dataset_root) else "")
                  + "; the title gives the kind the data choose and the predictive gains (constant minus drifting "
                  "−2 log-likelihood of the innovations) against their thresholds. A constant effect's drifting fits "
                  "stay inside the constant's band; a drifting one leaves it (docs/effects.md). An inconclusive test "
                  "(the constant fit outside the consistency band) fits no drift: its gain could not be read."),
        "misfit_shape": ("What shape has what is missing? Where the base fit's misfit lives (shaded: "
                         + (f"{d.shape['coordinate'].replace('_', ' ')} {d.shape['where'][0]:.3g}–{d.shape['where'][1]:.3g} "
                            f"{d.shape['unit']}, the {d.shape['component']} residual" if d.shape else "")
                         + "), the residual's binned mean ±1 standard error (clustered by landmark) along the whole "
                         "coordinate, and a smooth correction fitted to it (a cubic B-spline, ±1σ band). The form of "
                         "the effect to model, not a calibration: the landmarks' triangulation attenuates every "
                         "residual, so its size is a lower bound (docs/diagnosis.md)."),
        "residual_field": (f"Where in the image is the camera residual systematic? The mean residual ẑ − z per image "
                           f"cell (16 × 10; cells with fewer than 5 observations left out) for {fits}; arrows on one "
                           "scale, colour = the mean vector's length [px] (colour bar). A rotation-like field: "
                           "extrinsic rotation; one arrow everywhere: principal point; radial: focal length or "
                           "distortion. Residuals along the image motion (time offset, rolling shutter) average out "
                           "here, because the motion changes direction."),
        "residual_vs_row": row,
        "residual_vs_radius": (f"Focal length or distortion? The radial (solid) and tangential (dashed) residual "
                               f"component against the distance from the principal point, mean ±1 standard error "
                               f"(landmark-clustered) per bin of ≥ 20 observations, for {fits}; right: the RMS. A "
                               "focal-length error grows linearly with the radius, radial distortion with its cube "
                               "and higher powers, tangential distortion shows in the tangential component."),
        "residual_vs_speed": (f"Does the residual follow the image motion? The component along (solid) and across "
                              f"(dashed) the feature's image velocity against its image speed, mean ±1 standard error "
                              f"per equal-count bin (x = the bin's median speed), for {fits}; right: the RMS. A time "
                              "offset or a rolling shutter gives an along-motion residual growing with the speed."),
        "imu_residuals": (f"Does the IMU residual grow with the angular rate or the specific force? The whitened IMU "
                          f"rotation and velocity residual of each step at the updated state against the interval's "
                          f"mean angular rate and specific force per IMU axis, mean ±1 standard error per equal-count "
                          f"bin, for {fits}. At the updated state the filter has absorbed most of the IMU term "
                          "(values of a few hundredths of σ are normal); a trend clear of its error bars is the "
                          "signature of gyro or accelerometer intrinsics and g-sensitivity."),
        "innovations": (f"When does the model fail? Left: the χ²/dof of each step's landmark innovations (every "
                        f"landmark that triangulated, gated or not; 1 = the noise model). Right: the fraction the 95 % "
                        f"χ² gate rejects (10-step moving mean; 5 % expected) for {fits}. A missing effect shows as "
                        "bursts during fast motion."),
        "chi2_per_term": (f"Is each measurement term consistent with its noise model, second by second? χ²/dof of the "
                          f"ungated innovations of each second against the two-sided 95 % range of χ²(dof)/dof for "
                          f"that second's dof (gray), for {fits}; the legend counts the seconds outside. The IMU term "
                          "has no panel: in a filter its residual at the updated state is ≈ 0 by construction (the "
                          "new state absorbs it), which tests nothing; the smoother's IMU χ² is in rvio2 run's "
                          "summary.json (chi2_by_term)."),
        **{f"{s.name}_residuals": (f"Does the {s.name} ({s.folder}) agree with the estimate? Its residual ẑ − z per "
                                  f"component over time, at the estimate, for {fits}; the title gives the RMS and the "
                                  "mean (a constant mean is an offset the model lacks)." ) for s in AIDING_SENSORS},
        "imu_residuals_time": (f"Is the IMU term's residual structured in time? The whitened IMU residual (rotation, "
                               f"position, velocity; per axis) at the updated state over time, for {fits}."),
    }
    return out


# the report's figures in two parts of about equal cost, for two worker processes (measured on the 30 s
# of benchmarks/bench_diagnose.py, one process, in s: residual_field 0.65, residual_vs_row 0.33,
# residual_vs_radius 0.55, residual_vs_speed 0.64, imu_residuals 0.93, innovations 0.72, chi2_per_term
# 0.30, effect_tests 0.66, refits 0.47, estimate 0.24, drift 0.21)
FIGURE_PARTS = (("effect_tests", "refits", "drift", "residual_field", "residual_vs_row", "residual_vs_radius"),
                ("estimate", "misfit_shape", "residual_vs_speed", "imu_residuals", "innovations", "chi2_per_term"))


def figure_part(d: Diagnosis, fits: dict, row_fits: dict | None, camera, out_dir: Path, names) -> dict[str, str]:
    """The report's figures ``names`` (of ``FIGURE_PARTS``) that apply to ``d``, written under ``out_dir``
    (one process's part: write_diagnosis runs the parts on the diagnosis's workers); returns
    ``{figure name: file name}``. The residual figures need ``camera`` (None: none of them)."""
    names = list(names)
    out = {}
    if d.candidates.tests and "effect_tests" in names:
        effect_figure(d, out_dir / "effect_tests.png")
        out["effect_tests"] = "effect_tests.png"
    if d.candidates.tests and "refits" in names:
        refit_figure(d, out_dir / "refits.png")
        out["refits"] = "refits.png"
    if d.after is not None and "estimate" in names:
        estimate_figure(d, out_dir / "estimate.png")
        out["estimate"] = "estimate.png"
    if d.shape is not None and "misfit_shape" in names:
        from .shape import shape_figure

        out["misfit_shape"] = shape_figure(d.shape, out_dir / "misfit_shape.png")
    if d.drift and "drift" in names:
        from .drift import drift_figure

        shift = float(d.data.get("time_origin", {}).get("after_first_imu_s", 0.0))
        out["drift"] = drift_figure(d.drift, read_variations(d.dataset_root, shift), out_dir / "drift.png",
                                    d.data.get("time_origin", {}).get("what", "the first image"))
    residual = [n for n in names if n in RESIDUAL_FIGURES]
    if camera is not None and residual:
        out.update(residual_figures(fits, camera, out_dir, row_fits=row_fits, only=residual))
    return out
