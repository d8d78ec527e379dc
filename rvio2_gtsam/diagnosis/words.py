"""The diagnosis in words: numbers with their σ, each candidate's status, the headline and the verdict's
sentences, a location of the misfit and a noise test before → after (one wording for diagnosis.json, the
report and the terminal)."""
from __future__ import annotations

import html
import math

import numpy as np
from factors.effects import get_effect

from .effect_tests import COMPARABLE_FRACTION, NEEDED_SHARE, Candidates, ate_worse
from .outcome import Diagnosis


def _f(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


# ------------------------------------------------------------------------------ words and numbers
def units_of(name: str) -> str:
    """The unit of an effect's parameters (factors.effects); dimensionless ones say so."""
    return get_effect(name).units or "dimensionless"


def model_words(effects) -> str:
    """A model for a reader: ``nominal calibration`` or ``nominal calibration + time_offset, ...``."""
    effects = list(effects)
    return "nominal calibration" + (" + " + ", ".join(effects) if effects else " (no effect estimated)")


def _decimals(sigma: float) -> int | None:
    """Decimals that show ``sigma`` to two significant digits; None when fixed notation would need more than 7."""
    if not (np.isfinite(sigma) and sigma > 0):
        return None
    d = max(0, 1 - int(math.floor(math.log10(sigma))))
    return d if d <= 7 else None


def fmt_num(v: float, sigma: float | None = None) -> str:
    """``v`` at the precision of ``sigma`` (two significant digits of σ), else 5 significant digits."""
    if v is None or not np.isfinite(v):
        return "–"
    d = _decimals(sigma) if sigma is not None else None
    if d is None:
        return f"{v:.5g}"
    return f"{v:.{d}f}"


def fmt_pm(v: float, sigma: float) -> str:
    """``v ± σ`` (1σ) with σ to two significant digits and ``v`` to the same decimal; a common power
    of ten when fixed notation would need more than 7 decimals."""
    if v is None or not np.isfinite(v):
        return "–"
    if sigma is None or not np.isfinite(sigma) or sigma <= 0:
        return f"{v:.5g}"
    d = _decimals(sigma)
    if d is not None:
        return f"{v:.{d}f} ± {sigma:.{d}f}"
    es = int(math.floor(math.log10(sigma)))
    e = int(math.floor(math.log10(abs(v)))) if v != 0 and abs(v) > sigma else es
    k = max(0, e - es + 1)
    return f"({v / 10 ** e:.{k}f} ± {sigma / 10 ** e:.{k}f})e{e}"


def _p_text(e: dict) -> str:
    p, lp = e.get("p_value"), e.get("log10_p")
    if p is not None and p > 1e-300:
        return f"{p:.2g}"
    if lp is not None:
        return f"10^{lp:.0f}"
    return "–"


def _p_html(e: dict) -> str:
    t = _p_text(e)
    if t.startswith("10^"):
        return f"10<sup>{html.escape(t[3:].replace('-', '−'))}</sup>"
    return html.escape(t)


def _ate_p_words(t) -> str:
    """How sure the comparison of the two ATEs is (effect_tests.ate_worse)."""
    p = getattr(t, "ate_p", float("nan"))
    if not np.isfinite(p):
        return " (too few poses to test it)"
    return f" (paired over time: p = {p:.1g})" if p >= 1e-4 else " (paired over time: p < 1e-4)"


def status_words(t, c: Candidates) -> str:
    """What the diagnosis concludes about one candidate, in words (report table, terminal, json)."""
    if t.error is not None and t.diverged:
        return f"refit diverged (stopped at {100 * t.stopped_at:.0f} % of the data): not evidence"
    if t.error is not None:
        return "refit failed"
    if getattr(t, "absorbed_by", None):
        share = getattr(t, "absorbed_share", float("nan"))
        pct = ("" if not np.isfinite(share) else f" ({t.absorbed_by}'s refit removes all it explains)" if share >= 1
               else f" ({t.absorbed_by}'s refit removes {100 * share:.0f} % of what it explains)")
        return f"absorbs the same misfit as {t.absorbed_by}{pct}"
    if getattr(t, "leaves_misfit", False):
        u = c.unexplained[0][0] if getattr(c, "unexplained", None) else None
        share = t.removes[c.location.locations.index(u)][1] if u is not None and t.removes else float("nan")
        where = "" if u is None else f" at {u.words().split(':')[0]}"
        pct = "" if not np.isfinite(share) else f", removing {100 * share:.0f} % of it"
        return f"significant and predicts better, but its refit leaves the misfit{where}{pct}: not the explanation"
    if getattr(t, "not_needed", False):
        share = getattr(t, "excess_removed", float("nan"))
        pct = (f"its refit removes {100 * share:.0f} % of the base fit's excess χ²/dof" if np.isfinite(share)
               else "the base fit has no excess χ²/dof to remove")
        return (f"significant, not needed: nothing is localized and χ²/dof is inside the band; {pct} "
                f"({c.base.chi2_per_dof_ungated:.3f} → {t.chi2_per_dof_ungated:.3f})")
    if t.recommended:
        return "recommended: explains the data" if t.explains_data else "recommended: explains part of the misfit"
    if t.finding:
        why = ("its refit predicts the measurements worse" if not t.predictive_gain > 0 else
               "its refit predicts the second half of the data worse" if not t.predictive_gain_late > 0 else
               f"its refit's ATE is {t.ate_ratio:.2f}× the model's{_ate_p_words(t)}" if ate_worse(t) else
               "its estimate is implausible")
        return f"significant, not recommended: {why}" + ("" if t.plausible else " (implausible estimate)")
    if not t.observable:
        return "not informed by this motion (unobservable)"
    if t.diverged:
        return "refit diverged: not evidence"
    if t.p_value < c.threshold:
        return "significant"
    return "not significant"


def headline(d: Diagnosis, js: dict) -> str:
    """The report's first sentence: the verdict in words, naming an effect only when its refit explains
    the data (or, said so, part of the misfit); then where the misfit lives when it is not localized and the
    data are not consistent (misfit_location.excess_peak: a description)."""
    words = _verdict_words(d, js)
    peak = (js.get("misfit_location_tests") or {}).get("excess_peak")
    if js["verdict"] != "consistent" and not js.get("misfit_location") and peak:
        words += f" Where: no significant structure along any coordinate; {peak['words']}."
    return words


def _verdict_words(d: Diagnosis, js: dict) -> str:
    c = d.candidates
    lo, hi = c.band
    chi = js["chi2_per_dof"]
    band = f"the band {lo:.2f}–{hi:.2f} a correct model gives"
    v = js["verdict"]
    if v == "consistent":
        tests = (js.get("misfit_location_tests") or {}).get("tests")
        where = f", and the residuals show no structure in any of {tests} bins along time and the image" if tests else ""
        spare = [e["name"] for e in js["effects"] if e.get("not_needed")]
        but = (f" {', '.join(spare)} {'are' if len(spare) > 1 else 'is'} significant but not needed: "
               f"{'their refits remove' if len(spare) > 1 else 'its refit removes'} less than "
               f"{100 * NEEDED_SHARE:.0f} % of the small excess χ²/dof there is." if spare else "")
        return f"Consistent: no candidate effect is recommended, χ²/dof {chi:.3f} is inside {band}{where}.{but}"
    if v.startswith("add ") and "after" in js:
        name, a = js["after"]["added"], js["after"]
        absorbed = [e["name"] for e in js["effects"] if e.get("absorbed_by") == name]
        also = (f" {len(absorbed)} other significant effect{'s' if len(absorbed) > 1 else ''} "
                f"({', '.join(absorbed)}) absorb{'' if len(absorbed) > 1 else 's'} the same misfit "
                f"(listed under {name}, not as findings of {'their' if len(absorbed) > 1 else 'its'} own).") \
            if absorbed else ""
        others = [g["head"] for g in js.get("groups", []) if g["head"] != name and g["recommended"]]
        if others:
            also += (f" Also recommended, for a different part of the misfit: {', '.join(others)} (diagnose again "
                     f"after adding {name}).")
        dr = a.get("drifting")
        if dr:
            from .drift import rate_words

            how = (f"drifting linearly at {rate_words(name, dr['rate'], dr['rate_sigma'])}" if dr["kind"] == "linear"
                   else f"drifting as a random walk of {dr['density']:.2g} per √s")
            also = (f" Held constant, its refit leaves a structure in the residuals; held {how} "
                    f"({dr['option']}), it removes it." if d.after_fit is not None else
                    f" It is not constant: {how} ({dr['option']}).") + also
        if v == f"add {name}":
            if a["chi2_per_dof"] < lo:  # below the band: the misfit is gone; the σ was measured with it in
                return (f"Add {name}: its refit explains the data (χ²/dof {chi:.3f} → {a['chi2_per_dof']:.3f}, "
                        f"below {band}: the pixel σ of {js.get('pixel_noise_px') or float('nan'):.3g} px was "
                        f"measured while the misfit was in the residuals; with {name} added, --pixel-noise "
                        f"measure gives the smaller σ) and predicts the measurements better.{also}")
            return (f"Add {name}{', drifting' if dr else ''}: its refit explains the data (χ²/dof {chi:.3f} → "
                    f"{a['chi2_per_dof']:.3f}, inside {band}) and predicts the measurements better.{also}")
        return (f"No candidate explains the misfit: χ²/dof is {chi:.3f}, and no refit brings it inside {band}. "
                f"The best, {name}, predicts the measurements better (χ²/dof → {a['chi2_per_dof']:.3f}): a step, "
                f"not the explanation. Add it and diagnose again; what remains is a second effect or something no "
                f"candidate is (see the noise tests and the figures).{also}")
    if js.get("unexplained"):
        return unexplained_headline(js, band)
    sig = [e["name"] for e in js["effects"] if e.get("finding")]
    return (f"No candidate explains the misfit: χ²/dof {chi:.3f} is outside {band}, and no significant effect's "
            f"refit predicts the data better" + (f" ({len(sig)} {'are' if len(sig) > 1 else 'is'} significant, "
                                                   f"absorbing part of a misfit without explaining it)" if sig else "")
            + ". Look at the noise tests and the figures.")


NEAREST_SHARE = 0.5  # the headline names the nearest candidate of an unexplained location only when it removes this much of it


def unexplained_headline(js: dict, band: str) -> str:
    """The headline when the base fit's misfit is localized where no recommended refit removes it."""
    u = js["unexplained"][0]
    rec = [e["name"] for e in js["effects"] if e.get("leaves_misfit")]
    words = f"No candidate explains the misfit at {u['words']}. What lives there: {u['physics']}."
    pct = u.get("removed_share")
    if u.get("nearest") is not None and pct is not None and pct >= NEAREST_SHARE:
        words += f" The nearest candidate, {u['nearest']}, removes {100 * pct:.0f} % of it."
    elif pct is not None:
        words += f" No candidate's refit removes as much as {100 * NEAREST_SHARE:.0f} % of it (at most {100 * pct:.0f} %)."

    if rec:
        chi = {e["name"]: (e.get("refit") or {}).get("chi2_per_dof") for e in js["effects"]}
        what = ", ".join(f"{n} (refit χ²/dof {chi[n]:.3f})" if chi.get(n) is not None else n for n in rec)
        words += (f" {what} {'is' if len(rec) == 1 else 'are'} significant and predict{'s' if len(rec) == 1 else ''} "
                  f"the data better, but {'its refit leaves' if len(rec) == 1 else 'their refits leave'} this structure: "
                  f"a χ²/dof inside {band} is not the explanation. Adding {rec[0]} is a step "
                  f"(rvio2 diagnose … --with {rec[0]}), not the answer.")
    more = len(js["unexplained"]) - 1
    if more > 0:
        words += f" {more} more location{'s' if more > 1 else ''} unexplained (misfit_location)."
    shape = js.get("missing_shape")
    if shape and shape.get("coordinate") == u.get("coordinate"):
        words += f" Its shape: {shape['words'][0].upper() + shape['words'][1:]}."
    return words + " Model the effect that lives there (docs/effects.md, Adding an effect) and diagnose again."


# ------------------------------------------------------------------------------ report.html
def _few_matched(fraction) -> bool:
    """Whether a statistic over the innovations two fits share (the LR, the predictive gain) rests on fewer
    than ``COMPARABLE_FRACTION`` of the base fit's innovations: withheld from the LR column, said at the gain."""
    return fraction is not None and np.isfinite(fraction) and fraction < COMPARABLE_FRACTION


def matched_words(fraction: float) -> str:
    return (f"withheld: only {100 * fraction:.0f} % of the model's innovations have a match in this refit "
            f"(< {100 * COMPARABLE_FRACTION:.0f} %: it processed other landmarks)")


def location_words(loc: dict) -> str:
    """A location of diagnosis.json's ``misfit_location`` in words (misfit_location.Location.words)."""
    from .misfit_location import Location

    fields = {k: (float("nan") if v is None else v) for k, v in loc.items() if k in Location.__dataclass_fields__}
    return Location(**fields).words()


def noise_change(before: dict, after: dict) -> str:
    """A noise test before → after adding the verdict's effect, in words."""
    if before["name"] == "pixel_noise":
        return (f"the innovations want {before['estimate']:.3g} → {after['estimate']:.3g} px "
                f"(the model has {after['expected']:.3g} px); {'still part of the misfit' if after['significant'] else 'consistent'}")
    return (f"{100 * before['estimate']:.1f} % → {100 * after['estimate']:.1f} % of the landmarks beyond the "
            f"{100 * (1 - after['expected']):g} % quantile ({100 * after['expected']:.1f} % expected); "
            f"{'still heavy-tailed' if after['significant'] else 'no heavy tails'}")
