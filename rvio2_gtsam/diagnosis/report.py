"""The diagnosis of one data set and model, and its outputs (CONVENTIONS §6):
``diagnosis.json``, the PNG figures and a one-page ``report.html`` that links them.

``diagnose`` fits the model (the base), refits it with every candidate effect (effect_tests),
and takes the first-ranked finding's refit as the "after" of a before/after report: χ²/dof, ATE
where there is ground truth, the residual figures side by side, and the added parameter's
estimate ± 3σ over time against its truth when a ``truth.json`` lies next to the data set
(the simulator writes one).

``diagnosis.json`` holds the keys of CONVENTIONS §6; extensions (documented here):
top level ``chi2_per_dof_gated`` (the filter's own, landmarks the 95 % gate accepted),
``dof``, ``gated_fraction``, ``ate_m``, ``alpha``, ``per_test_threshold``, ``chi2_band``,
``observable_ratio``, ``skipped`` (effects not applicable), ``signature`` (residual summary
numbers, residuals.signature), ``after`` (the refit with the first-ranked finding), ``figures``,
``seconds``; per effect ``log10_p``, ``nominal``, ``sigma_ratio``, ``finding``, ``explains_data`` (the refit's χ²/dof is inside the band), ``diverged``,
``refit`` (its χ²/dof ungated and gated, gated fraction, ATE), ``truth`` (with a truth.json), ``error``.
``chi2_per_dof`` is the **ungated** camera innovation χ²/dof of the base fit (every landmark that
triangulated), the honest comparison of model and measurements (recording.py).
"""
from __future__ import annotations

import html
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from factors.effects import get_effect

from ..estimator.model import Model
from .effect_tests import ALPHA, OBSERVABLE_RATIO, Candidates, run_effect_tests
from .explanations import explanation
from .figures import pyplot, save_figure
from .recording import FitRecord
from .residuals import figures as residual_figures
from .residuals import signature


@dataclass
class Diagnosis:
    dataset_root: str
    candidates: Candidates
    after_name: str | None  # the first-ranked finding, added in the "after" fit
    truth: dict | None  # effect name -> true value (truth.json), if known
    ate_base: float | None
    ate_after: float | None

    @property
    def model(self) -> Model:
        return self.candidates.model

    @property
    def base(self) -> FitRecord:
        return self.candidates.base

    @property
    def after(self) -> FitRecord | None:
        return None if self.after_name is None else self.candidates.refits[self.after_name]

    @property
    def first(self):
        return self.candidates.tests[0] if self.candidates.tests else None


def read_truth(dataset_root) -> dict | None:
    """``{effect: value}`` from ``DATASET/truth.json`` (the simulator's), or None."""
    p = Path(dataset_root) / "truth.json"
    if not p.is_file():
        return None
    try:
        t = json.loads(p.read_text())
        return {k: np.asarray(v["value"], dtype=float) for k, v in t["effects"].items()}
    except (ValueError, KeyError, TypeError):
        return None


def diagnose(dataset, model: Model, window: int = 15, init: str = "rest", workers: int | None = None,
             options: dict | None = None, truth: dict | None = None, progress: bool = False) -> Diagnosis:
    """Fit, test every candidate effect, pick the first-ranked finding as the "after"."""
    from ..estimator.run import ate_against_groundtruth

    cand = run_effect_tests(dataset, model, window, init, workers, options, progress=progress)
    if truth is None:
        truth = read_truth(dataset.root)
    first = next((t for t in cand.tests if t.recommended), None)
    a0 = ate_against_groundtruth(cand.base.result, dataset)
    after = None if first is None else first.name
    a1 = None if after is None else ate_against_groundtruth(cand.refits[after].result, dataset)
    return Diagnosis(str(dataset.root), cand, after, truth, None if a0 is None else float(a0.rmse_m),
                     None if a1 is None else float(a1.rmse_m))


def _f(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def diagnosis_json(d: Diagnosis, figures: dict | None = None, camera=None) -> dict:
    c = d.candidates
    b = d.base
    effects = []
    for t in c.tests:
        entry = {"name": t.name, "statistic": _f(t.statistic), "dof": int(t.dof), "p_value": _f(t.p_value),
                 "observable": bool(t.observable), "estimate": list(map(float, t.estimate)),
                 "sigma": list(map(float, t.sigma)),
                 "explanation": explanation(t.name, t.observable, t.finding),
                 "log10_p": _f(t.log10_p), "nominal": list(map(float, t.nominal)),
                 "sigma_ratio": list(map(float, t.sigma_ratio)), "finding": bool(t.finding),
                 "recommended": bool(t.recommended),
                 "predictive_gain": {"all": _f(t.predictive_gain), "second_half": _f(t.predictive_gain_late),
                                     "ate_ratio": _f(t.ate_ratio)},
                 "explains_data": bool(t.explains_data), "diverged": bool(t.diverged), "plausible": bool(t.plausible),
                 "likelihood_ratio": {"statistic": _f(t.lr_statistic), "log10_p": _f(t.lr_log10_p),
                                      "common_fraction": _f(t.lr_common_fraction)},
                 "refit": {"chi2_per_dof": _f(t.chi2_per_dof_ungated), "chi2_per_dof_gated": _f(t.chi2_per_dof),
                           "gated_fraction": _f(t.gated_fraction), "ate_m": _f(t.ate_m), "seconds": _f(t.seconds)},
                 "error": t.error}
        if t.diverged:
            entry["explanation"] += (" The refit with this effect fits the data worse than the model without it, "
                                     "so the filter diverged: not evidence either way.")
        if not t.plausible and t.error is None:
            entry["explanation"] += (f" Implausible: the estimate is {t.prior_sigmas_from_nominal:.0f} prior σ from the "
                                     "nominal value, beyond what "
                                     "a sensor of this kind shows; the effect most likely absorbs a misfit of another "
                                     "kind (look at the effects ranked above it).")
        if t.finding and not t.recommended and t.error is None:
            why = ("its refit predicts the measurements worse" if not t.predictive_gain > 0 else
                   "its refit predicts the second half of the data worse" if not t.predictive_gain_late > 0 else
                   f"its refit's ATE is {t.ate_ratio:.2f}× the model's" if t.ate_ratio > 1 else "it is implausible")
            entry["explanation"] += f" Significant but not recommended: {why}, so it absorbs a misfit it does not explain."
        if d.truth is not None and t.name in d.truth:
            entry["truth"] = d.truth[t.name].tolist()
        effects.append(entry)
    out = {"verdict": c.verdict, "model": list(d.model.effects), "chi2_per_dof": _f(b.chi2_per_dof_ungated),
           "consistent": bool(c.consistent), "pixel_noise_px": float(d.model.pixel_noise),
           "effects": effects,
           "noise_tests": [{"name": n.name, "statistic": _f(n.statistic), "p_value": _f(n.p_value),
                            "log10_p": _f(n.log10_p), "estimate": _f(n.estimate), "expected": _f(n.expected),
                            "significant": n.significant, "explanation": n.explanation} for n in c.noise_tests],
           "chi2_per_dof_gated": _f(b.result.chi2_per_dof), "dof": int(b.chi2_ungated[1]),
           "gated_fraction": _f(b.gated_fraction), "ate_m": _f(d.ate_base), "alpha": c.alpha,
           "per_test_threshold": c.threshold, "chi2_band": list(c.band), "observable_ratio": OBSERVABLE_RATIO,
           "skipped": c.skipped, "seconds": round(c.seconds, 1)}
    if camera is not None:
        out["signature"] = signature(b, camera)
    if d.after is not None:
        a = d.after
        name = d.after_name
        out["after"] = {"added": name, "model": list(d.model.with_effect(name).effects),
                        "chi2_per_dof": _f(a.chi2_per_dof_ungated), "chi2_per_dof_gated": _f(a.result.chi2_per_dof),
                        "gated_fraction": _f(a.gated_fraction), "ate_m": _f(d.ate_after),
                        "estimate": a.result.effects[name][-1].tolist(),
                        "sigma": a.result.effect_sigmas[name][-1].tolist()}
        if camera is not None:
            out["after"]["signature"] = signature(a, camera)
        if d.truth is not None and name in d.truth:
            out["after"]["truth"] = d.truth[name].tolist()
    if figures:
        out["figures"] = figures
    return out


def effect_figure(d: Diagnosis, path: Path) -> None:
    """−log10 p of every candidate, observable or not, with the Bonferroni threshold."""
    plt = pyplot()
    tests = d.candidates.tests
    fig, ax = plt.subplots(figsize=(8, 0.35 * len(tests) + 1.4))
    names = [t.name for t in tests][::-1]
    vals = [(-t.log10_p if t.log10_p is not None and np.isfinite(t.log10_p) else 0.0) for t in tests][::-1]
    cap = 60.0
    colors = [("tab:red" if t.finding else "tab:gray" if (not t.observable or t.diverged) else "tab:blue")
              for t in tests][::-1]
    ax.barh(names, np.minimum(vals, cap), color=colors)
    for i, v in enumerate(vals):
        if v > cap:
            ax.text(cap, i, f" {v:.3g}", va="center", fontsize=7)
    ax.axvline(-math.log10(d.candidates.threshold), color="k", ls="--", lw=0.8)
    ax.set_xlabel("−log10 p (Wald test of the refit's estimate; capped at 60); dashed: Bonferroni threshold")
    ax.set_title("effect tests: red = finding, blue = observable, gray = unobservable or diverged", fontsize=8)
    ax.tick_params(labelsize=7)
    save_figure(fig, path)


def estimate_figure(d: Diagnosis, path: Path) -> None:
    """The added parameter's estimate ± 3σ over time, with its truth when known (Fig. 4 style)."""
    plt = pyplot()
    name = d.after_name
    e = get_effect(name)
    res = d.after.result
    t = (res.t_ns - res.t_ns[0]) * 1e-9
    scale, unit = {"time_offset": (1e3, "ms"), "rolling_shutter": (1e3, "ms"), "extrinsic_rotation": (np.degrees(1.0), "deg"),
                   "extrinsic_translation": (100.0, "cm")}.get(name, (1.0, e.units or "-"))
    n = e.dim
    fig, axes = plt.subplots(n, 1, figsize=(7.5, 1.6 * n + 1.0), sharex=True, squeeze=False)
    for i in range(n):
        ax = axes[i, 0]
        v = res.effects[name][:, i] * scale
        s = res.effect_sigmas[name][:, i] * scale
        ax.plot(t, v, color="tab:blue", label="estimate")
        ax.fill_between(t, v - 3 * s, v + 3 * s, color="tab:blue", alpha=0.2, label="± 3σ")
        if d.truth is not None and name in d.truth:
            ax.axhline(d.truth[name][i] * scale, color="k", ls="--", lw=0.9, label="truth")
        ax.set_ylabel(f"{e.params[i]} [{unit}]", fontsize=8)
        lo, hi = np.percentile(v[len(v) // 10:] - 3 * s[len(v) // 10:], 1), np.percentile(v[len(v) // 10:] + 3 * s[len(v) // 10:], 99)
        if d.truth is not None and name in d.truth:
            lo, hi = min(lo, d.truth[name][i] * scale), max(hi, d.truth[name][i] * scale)
        pad = 0.2 * (hi - lo + 1e-12)
        ax.set_ylim(lo - pad, hi + pad)
        if i == 0:
            ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"{name} added: estimate ± 3σ over time", fontsize=9)
    save_figure(fig, path)


def _lr_text(e: dict) -> str:
    lr = e.get("likelihood_ratio") or {}
    if lr.get("statistic") is None:
        return "–"
    return f"{lr['statistic']:.4g} ({lr['log10_p']:.1f})" if lr.get("log10_p") is not None else f"{lr['statistic']:.4g}"


def _html(d: Diagnosis, js: dict, figs: dict) -> str:
    esc = html.escape
    c = d.candidates
    rows = []
    for i, e in enumerate(js["effects"], 1):
        p = e["p_value"]
        lp = e.get("log10_p")
        ptxt = f"{p:.2e}" if p and p > 0 else (f"1e{lp:.0f}" if lp is not None else "–")
        est = ", ".join(f"{v:.5g} ± {s:.2g}" for v, s in zip(e["estimate"], e["sigma"]))
        truth = ", ".join(f"{v:.5g}" for v in e["truth"]) if "truth" in e else ""
        flag = ("recommended" if e.get("recommended") else "finding" if e["plausible"] else "finding (implausible)") if e["finding"] else (
            "unobservable" if not e["observable"] else ("diverged" if e["diverged"] else ""))
        rows.append(f"<tr class='{flag}'><td>{i}</td><td><b>{esc(e['name'])}</b></td><td>{e['statistic'] or 0:.4g}</td>"
                    f"<td>{e['dof']}</td><td>{ptxt}</td><td>{_lr_text(e)}</td>"
                    f"<td>{'yes' if e['observable'] else 'no'}</td><td>{flag}</td>"
                    f"<td>{esc(est)}</td><td>{esc(truth)}</td>"
                    f"<td>{(e['refit']['chi2_per_dof'] or float('nan')):.3f}{' ✓' if e['explains_data'] else ''}</td></tr>")
    expl = "".join(f"<li><b>{esc(e['name'])}</b>: {esc(e['explanation'])}</li>" for e in js["effects"])
    before_after = ""
    if "after" in js:
        a = js["after"]
        ate = lambda x: "–" if x is None else f"{x:.4f} m"  # noqa: E731
        est = ", ".join(f"{v:.5g} ± {3 * s:.2g} (3σ)" for v, s in zip(a["estimate"], a["sigma"]))
        truth = (", ".join(f"{v:.5g}" for v in a["truth"])) if "truth" in a else "unknown"
        before_after = (f"<h2>Before / after adding <code>{esc(a['added'])}</code></h2><table>"
                        "<tr><th></th><th>before</th><th>after</th></tr>"
                        f"<tr><td>model</td><td>{esc(str(js['model']))}</td><td>{esc(str(a['model']))}</td></tr>"
                        f"<tr><td>χ²/dof (ungated)</td><td>{js['chi2_per_dof']:.3f}</td><td>{a['chi2_per_dof']:.3f}</td></tr>"
                        f"<tr><td>χ²/dof (gated, the filter's)</td><td>{js['chi2_per_dof_gated']:.3f}</td>"
                        f"<td>{a['chi2_per_dof_gated']:.3f}</td></tr>"
                        f"<tr><td>landmarks rejected by the gate</td><td>{100 * (js['gated_fraction'] or 0.0):.1f} %</td>"
                        f"<td>{100 * (a['gated_fraction'] or 0.0):.1f} %</td></tr>"
                        f"<tr><td>ATE</td><td>{ate(js['ate_m'])}</td><td>{ate(a['ate_m'])}</td></tr>"
                        f"<tr><td>estimate</td><td>nominal</td><td>{esc(est)} (truth: {esc(truth)})</td></tr></table>")
    fig_html = "".join(f"<h3>{esc(k)}</h3><a href='{esc(v)}'><img src='{esc(v)}' style='max-width:100%'></a>"
                       for k, v in figs.items())
    verdict = {"consistent": "consistent: no effect is recommended and χ²/dof is inside the band",
               "no candidate explains the misfit": "not consistent, and no candidate effect explains the misfit "
               "(none is significant and predicts the data better); see the noise tests"}.get(js["verdict"], esc(js["verdict"]))
    noise = "".join(f"<li><b>{esc(n['name'])}</b> (p = {n['p_value']:.2g}): {esc(n['explanation'])}</li>"
                    for n in js.get("noise_tests", []))
    return f"""<!doctype html><html><head><meta charset='utf-8'><title>rvio2 diagnosis</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:auto;font-size:14px}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:3px 6px;font-size:12px}}tr.recommended{{background:#fbb}}tr.finding{{background:#fee}}tr.unobservable,tr.diverged{{color:#888}}</style>
</head><body><h1>Diagnosis of {esc(d.dataset_root)}</h1>
<p>Model: {esc(str(js['model']) if js['model'] else 'nominal (no effect estimated)')}; square-root filter.
χ²/dof of the camera innovations (every landmark that triangulated) {js['chi2_per_dof']:.3f} over {js['dof']} dof
(accepted band {c.band[0]:.3f}–{c.band[1]:.3f}); {100 * (js['gated_fraction'] or 0.0):.1f} % of the landmarks fail the 95 % gate.
<b>Verdict: {verdict}.</b></p><p>Noise model (pixel σ {js['pixel_noise_px']:.3g} px):</p><ul>{noise}</ul>
<p>Each candidate effect of CONVENTIONS §5 not in the model was added and the data refitted; the statistic is the Wald
test of the final estimate against the nominal value with the refit's posterior covariance (χ², dof = dimension).
A finding needs p &lt; {c.threshold:.2g} (α = {ALPHA:g}, Bonferroni over {len(c.tests)} candidates) and an observable
parameter (posterior σ &lt; {OBSERVABLE_RATIO} × prior σ on every component). Files: <a href='diagnosis.json'>diagnosis.json</a>.</p>
<p>The likelihood-ratio column refits nothing new: it compares the two fits' prediction-error log-likelihoods on the
landmarks and positions both used (statistic, log10 p).</p>
<h2>Effect tests (most evident first)</h2><table><tr><th>#</th><th>effect</th><th>Wald χ²</th><th>dof</th><th>p</th>
<th>LR χ² (log10 p)</th>
<th>observable</th><th></th><th>estimate ± σ</th><th>truth</th><th>χ²/dof of the refit (✓ inside the band)</th></tr>{''.join(rows)}</table>
{before_after}<h2>Figures</h2>{fig_html}<h2>What each effect looks like</h2><ul>{expl}</ul></body></html>"""


def write_diagnosis(out_dir, d: Diagnosis, camera) -> dict:
    """diagnosis.json, the figures and report.html, atomically (nothing partial on failure)."""
    from ..outputs import atomic_output_dir

    with atomic_output_dir(out_dir) as tmp:
        fits = {"before": d.base}
        if d.after is not None:
            fits[f"after (+{d.after_name})"] = d.after
        figs = residual_figures(fits, camera, tmp) if camera is not None else {}  # camera-less: IMU + position
        if any("position_residuals" in f.result.extra for f in fits.values()):
            from .position_figures import position_figures

            figs.update(position_figures(fits, tmp))
        effect_figure(d, tmp / "effect_tests.png")
        figs = {"effect_tests": "effect_tests.png", **figs}
        if d.after is not None:
            estimate_figure(d, tmp / "estimate.png")
            figs["estimate"] = "estimate.png"
        js = diagnosis_json(d, figs, camera)
        (tmp / "diagnosis.json").write_text(json.dumps(js, indent=1))
        (tmp / "report.html").write_text(_html(d, js, figs))
    return js


def summary_lines(js: dict) -> list[str]:
    """A short text summary for the terminal."""
    lines = [f"verdict: {js['verdict']}"]
    for n in js.get("noise_tests", []):
        lines.append(f"  noise: {n['name']}: {n['explanation']}")
    lines += [f"model {js['model'] or '(nominal)'}: chi2/dof {js['chi2_per_dof']:.3f} (gated {js['chi2_per_dof_gated']:.3f}), "
             f"{100 * (js['gated_fraction'] or 0.0):.0f}% gated, consistent: {js['consistent']}"]
    for i, e in enumerate(js["effects"], 1):
        lp = e.get("log10_p")
        mark = ("RECOMMENDED" if e.get("recommended") else
                "finding, not recommended" + ("" if e["plausible"] else " (implausible)")) if e["finding"] else (
            "unobservable" if not e["observable"] else "diverged" if e["diverged"] else "")
        lines.append(f"  {i:2d}. {e['name']:22s} W={e['statistic'] or 0:11.4g} dof={e['dof']} "
                     f"log10 p={lp if lp is None else round(lp, 1)} LR={_lr_text(e)} {mark}")
    if "after" in js:
        a = js["after"]
        lines.append(f"after adding {a['added']}: chi2/dof {a['chi2_per_dof']:.3f} (gated {a['chi2_per_dof_gated']:.3f}), "
                     f"ATE {js['ate_m']} -> {a['ate_m']} m, estimate {np.round(a['estimate'], 6).tolist()} "
                     f"± {np.round(a['sigma'], 6).tolist()}" + (f" (truth {np.round(a['truth'], 6).tolist()})" if 'truth' in a else ""))
    return lines
