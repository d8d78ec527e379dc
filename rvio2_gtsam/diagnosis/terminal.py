"""What ``rvio2 diagnose`` prints: the verdict, where the misfit lives, the noise tests, every candidate in
one line, the drift test and the after fit, from diagnosis.json."""
from __future__ import annotations

from factors.effects import get_effect

from .words import fmt_pm, location_words, model_words, noise_change


WHERE_LINES = 3  # locations of the misfit the terminal prints (diagnosis.json has all)


def summary_lines(js: dict) -> list[str]:
    """A short text summary for the terminal."""
    lines = [f"verdict: {js['verdict']}"]
    if js.get("headline"):
        lines.append(f"  {js['headline']}")
    for loc in js.get("misfit_location", [])[:WHERE_LINES]:
        lines.append(f"  where: {location_words(loc)} (log10 p {loc['log10_p']:.3g})")
    peak = (js.get("misfit_location_tests") or {}).get("excess_peak")
    if not js.get("misfit_location") and peak:
        lines.append(f"  where: no significant structure along any coordinate; {peak['words']}")
    if js.get("missing_shape"):
        lines.append(f"  shape: {js['missing_shape']['words']}")
    after_noise = {n["name"]: n for n in (js.get("after") or {}).get("noise_tests", [])}
    for n in js.get("noise_tests", []):
        lines.append(f"  noise: {n['name']}: {n['explanation']}")
        if n["name"] in after_noise:
            a = after_noise[n["name"]]
            lines.append(f"  noise: {n['name']} after adding {js['after']['added']}: {noise_change(n, a)}")
    lines += [f"model {model_words(js['model'])}: χ²/dof {js['chi2_per_dof']:.3g} (gated {js['chi2_per_dof_gated']:.3g}), "
              f"{100 * (js['gated_fraction'] or 0.0):.0f} % of landmarks gated, consistent: {'yes' if js['consistent'] else 'no'}"]
    for h in js.get("held", []):
        unit = f" [{h['units']}]" if h.get("units") else ""
        lines.append(f"  held {h['name']}: {', '.join(fmt_pm(v, s) for v, s in zip(h['estimate'], h['sigma']))}{unit} (±1σ, base fit)"
                     + (f"; truth {', '.join(f'{v:g}' for v in h['truth'])}" if "truth" in h else ""))
    lines += ["  candidate effects, most evident first (Wald test of the refit's estimate; refit χ²/dof; ±1σ):",
              f"  {'#':>2}  {'effect':26s} {'Wald χ²':>9} {'dof':>3} {'log10 p':>9} {'refit χ²/dof':>12}  "
              f"{'estimate ±1σ [unit]':36s} status"]
    for i, e in enumerate(js["effects"], 1):
        lp = e.get("log10_p")
        name = ("↳ " if e.get("absorbed_by") else "") + e["name"]
        refit = (e.get("refit") or {}).get("chi2_per_dof")
        unit = get_effect(e["name"]).units
        est = ", ".join(fmt_pm(v, s) for v, s in zip(e["estimate"][:3], e["sigma"][:3]))
        if len(e["estimate"]) > 3:
            est += ", …"
        est = (est + (f" [{unit}]" if unit else "")) if e["estimate"] else "–"
        if len(est) > 36:
            est = est[:35] + "…"
        stat = "–" if e["statistic"] is None else f"{e['statistic']:.3g}"
        lines.append(f"  {i:2d}. {name:26s} {stat:>9} {e['dof']:>3} {'–' if lp is None else f'{lp:.3g}':>9} "
                     f"{'–' if refit is None else f'{refit:.3g}':>12}  {est:36s} {e.get('status') or ''}")
    for t in js.get("drift_tests", []):
        lines.append(f"  drift: {t['explanation']}")
    if "after" in js:
        a = js["after"]
        unit = get_effect(a["added"]).units
        est = ", ".join(fmt_pm(v, s) for v, s in zip(a["estimate"], a["sigma"]))
        ate = "" if js.get("ate_m") is None or a.get("ate_m") is None else f", ATE {js['ate_m']:.3g} → {a['ate_m']:.3g} m"
        dr = a.get("drifting")
        at = " at the end of the run" if dr else ""
        truth = "" if "truth" not in a else f" (truth{' at the start' if dr else ''} {', '.join(f'{v:g}' for v in a['truth'])})"
        lines.append(f"after adding {a['added']}{' ' + dr['option'] if dr else ''}: χ²/dof {a['chi2_per_dof']:.3g} "
                     f"(gated {a['chi2_per_dof_gated']:.3g}){ate}, estimate{at} {est} {unit} (±1σ){truth}")
    return lines
