"""``report.html``: one page from diagnosis.json (the headline, the run, the noise model, the effect table,
every refit's estimates, where the misfit lives, before → after, constant or drifting, the figures with
their captions)."""
from __future__ import annotations

import html

from factors.effects import get_effect

from .effect_tests import ALPHA, COMPARABLE_FRACTION, OBSERVABLE_RATIO
from .outcome import Diagnosis, ESTIMATOR, dataset_name
from .words import _few_matched, _p_html, fmt_num, fmt_pm, location_words, model_words, units_of


def _ate_clause(js: dict) -> str:
    """The ground truth's part of the recommendation rule, in words (effect_tests.ate_worse)."""
    if js.get("ate_m") is None:
        return ""
    from .effect_tests import ATE_ALPHA, ATE_TOLERANCE

    return (f" and, with ground truth, does not make the trajectory worse: a refit whose ATE is more than "
            f"{100 * (ATE_TOLERANCE - 1):.0f} % above the model's, beyond chance (p &lt; {ATE_ALPHA:g}, the two fits' "
            f"pose errors compared block by block over time), is not recommended")


def _lr_text(e: dict) -> str:
    lr = e.get("likelihood_ratio") or {}
    if lr.get("statistic") is None:
        return "–"
    if lr.get("withheld"):
        return f"withheld ({100 * lr['common_fraction']:.0f} % matched)"
    return f"{lr['statistic']:.4g} ({lr['log10_p']:.1f})" if lr.get("log10_p") is not None else f"{lr['statistic']:.4g}"


def _gain_text(e: dict) -> str:
    g = e.get("predictive_gain") or {}
    if g.get("all") is None:
        return "–"
    frac = (e.get("likelihood_ratio") or {}).get("common_fraction")
    few = f" (on {100 * frac:.0f} % matched)" if _few_matched(frac) else ""
    return f"{g['all']:+,.0f}" + (f" / {g['second_half']:+,.0f}" if g.get("second_half") is not None else "") + few


def _row_class(e: dict) -> str:
    if e.get("absorbed_by"):
        return "absorbed"
    if e.get("recommended"):
        return "recommended"
    if e["finding"] or e.get("leaves_misfit"):
        return "finding"
    if not e["observable"] or e["diverged"] or e.get("error"):
        return "weak"
    return ""


def _effect_rows(js: dict) -> str:
    esc = html.escape
    rows = []
    for i, e in enumerate(js["effects"], 1):
        name = esc(e["name"])
        name = f"&nbsp;&nbsp;↳ {name}" if e.get("absorbed_by") else f"<b>{name}</b>"
        ref = e["refit"]["chi2_per_dof"]
        rows.append(f"<tr class='{_row_class(e)}'><td>{i}</td><td>{name}</td><td>{esc(e.get('status', ''))}</td>"
                    f"<td class='n'>{'–' if e['statistic'] is None else format(e['statistic'], '.4g')} ({e['dof']})</td>"
                    f"<td class='n'>{_p_html(e)}</td><td class='n'>{esc(_lr_text(e))}</td>"
                    f"<td class='n'>{'–' if ref is None else f'{ref:.3f}'}{' ✓' if e['explains_data'] else ''}</td>"
                    f"<td class='n'>{esc(_gain_text(e))}</td></tr>")
    return "".join(rows)


def _estimate_words(e: dict, v: float, s: float) -> str:
    """An estimate ± σ for the table; a refit stopped early (diverged) gives the values where it stopped."""
    if e.get("error") is None:
        return fmt_pm(v, s)
    if e.get("stopped_at") is not None:
        return f"{fmt_pm(v, s)} (where stopped, {100 * e['stopped_at']:.0f} %)"
    return "refit failed"


def _estimate_rows(js: dict, has_truth: bool) -> str:
    esc = html.escape
    rows = []
    for e in js["effects"]:
        n = len(e["estimate"])
        unit = e.get("units") or "dimensionless"
        for j in range(n):
            v, s = e["estimate"][j], e["sigma"][j]
            nom = e["nominal"][j] if j < len(e.get("nominal", [])) else None
            ratio = e["sigma_ratio"][j] if j < len(e.get("sigma_ratio", [])) else None
            first = j == 0
            cells = (f"<td rowspan='{n}'><b>{esc(e['name'])}</b></td>" if first else "")
            cells += (f"<td>{esc(e['params'][j] if 'params' in e else str(j + 1))}</td><td>{esc(unit)}</td>"
                      f"<td class='n'>{esc(fmt_num(nom, s) if nom is not None else '–')}</td>"
                      f"<td class='n'>{esc(_estimate_words(e, v, s))}</td>")
            if has_truth:
                tv = e["truth"][j] if "truth" in e else None
                dev = "–" if tv is None or not s else f"{(v - tv) / s:+.1f}"
                cells += f"<td class='n'>{esc(fmt_num(tv, s)) if tv is not None else '–'}</td><td class='n'>{dev}</td>"
            cells += f"<td class='n'>{'–' if ratio is None else f'{ratio:.2g}'}</td>"
            rows.append(f"<tr class='{_row_class(e)}'>{cells}</tr>")
    return "".join(rows)


def _metadata_html(js: dict) -> str:
    esc = html.escape
    ds, run = js.get("dataset", {}), js.get("run", {})
    rows = [("command", f"<code>{esc(run.get('command') or '–')}</code>"),
            ("rvio2-gtsam version", esc(run.get("version", "–"))),
            ("data set", f"{esc(ds.get('name', '–'))} <span class='dim'>({esc(ds.get('root', ''))})</span>")]
    if "span_s" in ds:
        parts = [f"{ds['span_s']:.1f} s of IMU data", f"{ds.get('images', 0)} images",
                 f"{ds.get('imu_samples', 0)} IMU samples"]
        if ds.get("track_observations"):
            parts.append(f"{ds['track_observations']} track observations of {ds.get('tracks', 0)} tracks")
        for name, n in (ds.get("measurements") or {}).items():
            parts.append(f"{n} {name} measurements")
        parts.append("ground truth" if ds.get("groundtruth") else "no ground truth")
        rows.append(("data", esc(", ".join(parts))))
    sim = ds.get("simulated")
    if sim:
        hidden = sim.get("hidden_effects") or {}
        hid = "; ".join(f"{k} = {', '.join(f'{x:g}' for x in v)} {units_of(k) if k in _known() else ''}".strip()
                        for k, v in hidden.items()) or "none"
        rows.append(("simulation", esc(f"{sim.get('trajectory', '?')} motion, {sim.get('duration_s', '?')} s, seed "
                                       f"{sim.get('seed', '?')}; hidden: {hid} (truth.json)")))
    if run:
        est = (f"{run.get('estimator_description', ESTIMATOR)}; window {run.get('window', '–')}, initialization "
               f"{run.get('init', '–')}; {run.get('fits', '?')} fits (the model and one refit per candidate"
               + (f", {run['fits_stopped_early']} of them stopped early as diverged" if run.get("fits_stopped_early") else "")
               + ")" + (f" and {run['drift_walks']} random-walk fits of the drift test" if run.get("drift_walks") else "")
               + f" in {run.get('seconds', '?')} s")
        if run.get("estimated_span_s") is not None:
            est += f"; estimated span {run['estimated_span_s']:.1f} s ({run.get('estimated_images', '?')} images)"
        rows.append(("estimator", esc(est)))
        imu = run.get("imu_noise") or {}
        if imu:
            rows.append(("noise model", esc(
                f"pixel σ {run.get('pixel_noise_px', js.get('pixel_noise_px')):.3g} px; gyro "
                f"{imu['gyro_noise_density']:.3g} rad/s/√Hz (walk {imu['gyro_random_walk']:.3g}), accel "
                f"{imu['accel_noise_density']:.3g} m/s²/√Hz (walk {imu['accel_random_walk']:.3g})")))
        rows.append(("written", esc(run.get("written", ""))))
    return "<table class='meta'>" + "".join(f"<tr><th>{k}</th><td>{v}</td></tr>" for k, v in rows) + "</table>"


def _known():
    from factors.effects import EFFECT_NAMES

    return EFFECT_NAMES


def _before_after_html(js: dict) -> str:
    if "after" not in js:
        return ""
    esc = html.escape
    a = js["after"]
    name = a["added"]
    e = get_effect(name)
    unit = e.units or "dimensionless"
    ate = lambda x: "–" if x is None else f"{100 * x:.2f} cm"  # noqa: E731
    nominal = next((x["nominal"] for x in js["effects"] if x["name"] == name), None)
    est = "<br>".join(f"{esc(p)} = {esc(fmt_pm(v, s))} {esc(unit)}" for p, v, s in zip(e.params, a["estimate"], a["sigma"]))
    nom = "<br>".join(f"{esc(p)} = {esc(fmt_num(v, s))} {esc(unit)}" for p, v, s in
                      zip(e.params, nominal or [], a["sigma"])) if nominal else "nominal"
    truth = ("<tr><td>truth (truth.json)</td><td colspan='2'>" + "<br>".join(
        f"{esc(p)} = {esc(fmt_num(v, s))} {esc(unit)}" for p, v, s in zip(e.params, a["truth"], a["sigma"]))
        + "</td></tr>") if "truth" in a else ""
    return (f"<h2>Before / after adding <code>{esc(name)}</code></h2><table>"
            "<tr><th></th><th>before</th><th>after</th></tr>"
            f"<tr><td>model</td><td>{esc(model_words(js['model']))}</td><td>{esc(model_words(a['model']))}</td></tr>"
            f"<tr><td>χ²/dof (ungated: every landmark that triangulated)</td><td class='n'>{js['chi2_per_dof']:.3f}</td>"
            f"<td class='n'>{a['chi2_per_dof']:.3f}</td></tr>"
            f"<tr><td>χ²/dof (gated: the filter's own)</td><td class='n'>{js['chi2_per_dof_gated']:.3f}</td>"
            f"<td class='n'>{a['chi2_per_dof_gated']:.3f}</td></tr>"
            f"<tr><td>landmarks rejected by the 95 % gate</td><td class='n'>{100 * (js['gated_fraction'] or 0.0):.1f} %</td>"
            f"<td class='n'>{100 * (a['gated_fraction'] or 0.0):.1f} %</td></tr>"
            + (f"<tr><td>ATE (position-and-yaw aligned)</td><td class='n'>{ate(js['ate_m'])}</td>"
               f"<td class='n'>{ate(a['ate_m'])}</td></tr>" if js.get("ate_m") is not None else "")
            + f"<tr><td>{esc(name)} (estimate ±1σ)</td><td>{nom}</td><td>{est}</td></tr>{truth}</table>")


def _where_html(js: dict) -> str:
    """The report's section "Where the misfit lives": the base fit's locations, what each refit removes of the
    first, the shape of what is missing."""
    esc = html.escape
    locs = js.get("misfit_location", [])
    fam = js.get("misfit_location_tests") or {}
    head = ("<h2>Where the misfit lives</h2><p>The base fit's residuals tested bin by bin along time, the image "
            "radius, row and field, the image speed, the angular rate, the track age, the parallax and each aiding "
            f"sensor's time: {fam.get('tests', 0)} bins, one family (a bin is significant below p = "
            f"{fam.get('per_test_threshold', float('nan')):.2g}, α = {ALPHA:g}). A candidate explains a localized "
            "misfit only if its refit removes the structure there (docs/diagnosis.md).</p>")
    if not locs:
        return head + "<p>No bin has a significant structure: the misfit, if any, is not localized.</p>"
    rows = "".join(
        f"<tr><td>{i}</td><td>{esc(location_words(x))}</td><td class='n'>{x['log10_p']:.3g}</td>"
        f"<td>{esc(x['physics'])}</td></tr>" for i, x in enumerate(locs[:10], 1))
    more = f"<p>{len(locs) - 10} more in diagnosis.json.</p>" if len(locs) > 10 else ""
    rem = [(e["name"], e["removes"][0]) for e in js["effects"] if e.get("removes")]
    rem.sort(key=lambda x: -(x[1]["share"] if x[1]["share"] is not None else -1))
    def pct(r):
        return "–" if r["share"] is None else f"{100 * r['share']:.0f} %"

    removes = ", ".join(f"{esc(n)} {pct(r)}{' (removed)' if r['removed'] else ''}" for n, r in rem[:6])
    shape = js.get("missing_shape")
    shape_html = f"<p><b>The shape of what is missing</b> (misfit_shape.png): {esc(shape['words'])}.</p>" if shape else ""
    return (head + "<table><tr><th>#</th><th>where</th><th>log10 p</th><th>what lives there</th></tr>" + rows + "</table>"
            + more + (f"<p>Share of the first location each refit removes: {removes}.</p>" if removes else "") + shape_html)


def _html(d: Diagnosis, js: dict, figs: dict) -> str:
    esc = html.escape
    c = d.candidates
    name = js.get("dataset", {}).get("name") or dataset_name(d.dataset_root)
    has_truth = any("truth" in e for e in js["effects"])
    noise = "".join(f"<li><b>{esc(n['name'])}</b> (p = {_p_html(n)}): {esc(n['explanation'])}</li>"
                    for n in js.get("noise_tests", []))
    caps = js.get("captions", {})
    fig_html = "".join(
        f"<figure id='{esc(k)}'><a href='{esc(v)}'><img src='{esc(v)}' alt='{esc(k)}'></a>"
        f"<figcaption><b>{esc(v)}.</b> {esc(caps.get(k, ''))}</figcaption></figure>" for k, v in figs.items())
    expl = "".join(f"<li><b>{esc(e['name'])}</b>: {esc(e['explanation'])}</li>" for e in js["effects"])
    skipped = "".join(f"<li><b>{esc(k)}</b>: {esc(v)}</li>" for k, v in js.get("skipped", {}).items())
    truth_head = "<th>truth</th><th>(estimate − truth)/σ</th>" if has_truth else ""
    model = esc(model_words(js["model"]))
    held = "".join(
        f"<br>held <code>{esc(h['name'])}</code> ({esc(', '.join(h['params']))}): "
        f"{esc(', '.join(fmt_pm(v, s) for v, s in zip(h['estimate'], h['sigma'])))} {esc(h.get('units') or '')} (±1σ, base fit)"
        + (f"; truth {esc(', '.join(f'{v:g}' for v in h['truth']))}" if "truth" in h else "")
        for h in js.get("held", []))
    held = held + "<br>" if held else ""
    drift = "".join(f"<li><b>{esc(t['name'])}</b> ({'held by the model' if t['held'] == 'held' else 'the verdict' + chr(39) + 's effect'}): "
                    f"{esc(t['explanation'])}</li>" for t in js.get("drift_tests", []))
    drift = ("<h2>Constant or drifting?</h2><p>Each effect the model holds and the best recommended effect, refitted as "
             "a linear drift and as random walks (docs/effects.md): drifting when one predicts the innovations better "
             f"than the constant beyond its threshold (α = {ALPHA:g}, Bonferroni over the alternatives tried).</p>"
             f"<ul>{drift}</ul>") if drift else ""
    return f"""<!doctype html><html><head><meta charset='utf-8'><title>Diagnosis of {esc(name)}</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:auto;font-size:14px;line-height:1.35}}
table{{border-collapse:collapse;margin:6px 0}}td,th{{border:1px solid #ccc;padding:3px 6px;font-size:12px;vertical-align:top}}
th{{background:#f4f4f4;text-align:left}}td.n{{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}}
tr.recommended{{background:#fbb}}tr.absorbed{{background:#fde8e6}}tr.finding{{background:#fff0dd}}tr.weak{{color:#888}}
table.meta th{{width:160px}}.dim{{color:#888}}.headline{{font-size:16px;padding:8px;border-left:4px solid #c33;background:#faf6f6}}
figure{{margin:18px 0}}figure img{{max-width:100%;border:1px solid #eee}}figcaption{{font-size:13px;color:#333}}</style>
</head><body><h1>Diagnosis of {esc(name)}</h1>
<p class='headline'><b>{esc(js['headline'])}</b></p>
<p>Model: {model}.{held} χ²/dof of the camera innovations (every landmark that triangulated, ungated)
{js['chi2_per_dof']:.3f} over {js['dof']} dof (band {c.band[0]:.3f}–{c.band[1]:.3f}); {100 * (js['gated_fraction'] or 0.0):.1f} %
of the landmarks fail the 95 % gate. Verdict (diagnosis.json): <code>{esc(js['verdict'])}</code>.</p>
<h2>Run</h2>{_metadata_html(js)}
<h2>Noise model</h2><p>Pixel σ {js['pixel_noise_px']:.3g} px.</p><ul>{noise}</ul>
<h2>Effect tests (most evident first)</h2>
<p>Each candidate effect (docs/effects.md) not in the model was added and the data refitted. The statistic is the Wald
test of the refit's final estimate against the nominal value with the refit's posterior covariance (χ², dof = the
effect's dimension); LR is the likelihood-ratio test of the same refit (statistic, log10 p), and, like the predictive
gain, is computed over the innovations both fits produced: it is withheld when fewer than
{100 * COMPARABLE_FRACTION:.0f} % of the model's innovations have a match in the refit (the share is said at the gain). A finding needs
p &lt; {c.threshold:.2g} (α = {ALPHA:g}, Bonferroni over {len(c.tests)} candidates), an observable parameter
(posterior σ &lt; {OBSERVABLE_RATIO} × prior σ on every component) and a refit that did not diverge; it is recommended
when its refit also predicts the data better (predictive gain &gt; 0 on all data and on the second half){_ate_clause(js)}.
Findings whose explained part of the model's residual a better refit removes as well (at least half of it, measured per
camera observation) are listed under it (↳, "absorbs the same misfit as"): what they explain, that one explains.
Files: <a href='diagnosis.json'>diagnosis.json</a>.</p>
<table><tr><th>#</th><th>effect</th><th>conclusion</th><th>Wald χ² (dof)</th><th>p</th><th>LR χ² (log10 p)</th>
<th>refit χ²/dof (✓ inside the band)</th><th>predictive gain (all / second half)</th></tr>{_effect_rows(js)}</table>
<h2>Estimates of every refit (±1σ)</h2>
<p>Each candidate's parameters as its refit estimated them, in the units of factors/effects.py, with the nominal
value the test compares against{'; truth from truth.json next to the data set' if has_truth else ''}.
σ_post/σ_prior &lt; {OBSERVABLE_RATIO} on every parameter = informed by the data.</p>
<table><tr><th>effect</th><th>parameter</th><th>unit</th><th>nominal</th><th>estimate ±1σ</th>{truth_head}
<th>σ_post/σ_prior</th></tr>{_estimate_rows(js, has_truth)}</table>
{('<p>Not tested (not applicable to this data set):</p><ul>' + skipped + '</ul>') if skipped else ''}
{_where_html(js)}{_before_after_html(js)}{drift}<h2>Figures</h2>{fig_html}<h2>What each effect looks like</h2><ul>{expl}</ul></body></html>"""
