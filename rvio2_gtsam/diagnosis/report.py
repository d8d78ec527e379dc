"""The diagnosis of one data set and model, and its outputs (CONVENTIONS §6):
``diagnosis.json``, the PNG figures and a one-page ``report.html`` that links them.

``diagnose`` fits the model (the base), refits it with every candidate effect (effect_tests),
and takes the first recommended finding that no other absorbs (the verdict's) as the "after" of a
before/after report: χ²/dof, ATE where there is ground truth, the residual figures side by side, and
the added parameter's estimate ±1σ / ±3σ over time against its truth when a ``truth.json`` lies next
to the data set (the simulator writes one).

``diagnosis.json`` holds the keys of CONVENTIONS §6; extensions (documented here):
top level ``verdict``, ``headline`` (the report's first sentence), ``groups`` (each head finding
and the findings that absorb the same misfit), ``dataset`` (name, root, span, images, IMU samples,
simulation parameters with a truth.json), ``run`` (command line, rvio2-gtsam version, estimator,
window, initialization, noise), ``chi2_per_dof_gated`` (the filter's own, landmarks the 95 % gate
accepted), ``dof``, ``gated_fraction``, ``ate_m``, ``alpha``, ``per_test_threshold``, ``chi2_band``,
``observable_ratio``, ``skipped`` (effects not applicable), ``signature`` (residual summary
numbers, residuals.signature), ``after`` (the refit with the verdict's effect), ``figures``,
``captions`` (what each figure answers), ``seconds``; per effect ``params``, ``units``
(factors.effects), ``log10_p``, ``nominal``, ``sigma_ratio``, ``finding``, ``recommended``,
``absorbed_by`` (the head whose refit explains the same misfit better, or null) and
``absorbed_share``, ``status`` (the report's words), ``explains_data`` (the refit's χ²/dof is
inside the band), ``diverged``, ``plausible``, ``predictive_gain``, ``likelihood_ratio``,
``refit`` (its χ²/dof ungated and gated, gated fraction, ATE), ``truth`` (with a truth.json),
``error``. Every ``sigma`` is 1σ.
``chi2_per_dof`` is the **ungated** camera innovation χ²/dof of the base fit (every landmark that
triangulated), the honest comparison of model and measurements (recording.py).
"""
from __future__ import annotations

import datetime
import html
import json
import math
import re
import shlex
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from factors.effects import get_effect

from .. import timebase
from ..estimator.model import Model
from ..sensors import AIDING_SENSORS
from .effect_tests import ALPHA, COMPARABLE_FRACTION, OBSERVABLE_RATIO, Candidates, ate_worse, run_effect_tests
from .explanations import explanation
from .figures import log_axis, pyplot, save_figure
from .pool import shared_executor, shared_pool
from .recording import FitRecord
from .residuals import RESIDUAL_FIGURES
from .residuals import figures as residual_figures
from .residuals import signature

ESTIMATOR = "square-root filter (R-VIO2, rvio2 run --estimator filter), recording innovations and residuals"


@dataclass
class Diagnosis:
    dataset_root: str
    candidates: Candidates
    after_name: str | None  # the verdict's effect (first recommended finding no other absorbs), added in the "after" fit
    truth: dict | None  # effect name -> true value (truth.json), if known
    ate_base: float | None
    ate_after: float | None
    data: dict = field(default_factory=dict)  # data_summary(dataset): span, images, IMU samples, ...
    run: dict = field(default_factory=dict)  # estimator settings of the fits (window, init, options)
    drift: list = field(default_factory=list)  # [drift.DriftTest]: constant or drifting, per held / added effect
    after_fit: FitRecord | None = None  # the after when the verdict's effect drifts (its drifting fit), else its refit
    after_location: object = None  # misfit_location.MisfitLocation of after_fit
    shape: dict | None = None  # shape.missing_shape of the first unexplained (else the first) location

    @property
    def model(self) -> Model:
        return self.candidates.model

    @property
    def base(self) -> FitRecord:
        return self.candidates.base

    @property
    def after(self) -> FitRecord | None:
        if self.after_name is None:
            return None
        return self.after_fit if self.after_fit is not None else self.candidates.refits[self.after_name]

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


def read_variations(dataset_root, shift_s: float = 0.0) -> dict | None:
    """truth.json's ``variations`` (the true values of drifting effects over time, in seconds since the
    first IMU sample), or None; ``shift_s`` is subtracted from their times (to the report's axis,
    timebase: the first image is ``shift_s`` after the first IMU sample)."""
    p = Path(dataset_root) / "truth.json"
    try:
        var = json.loads(p.read_text()).get("variations") if p.is_file() else None
    except (ValueError, AttributeError):
        return None
    if not isinstance(var, dict):
        return None
    return {k: {**v, "t_s": (np.asarray(v["t_s"], dtype=float) - shift_s).tolist()} for k, v in var.items()
            if isinstance(v, dict) and "t_s" in v}


def final_path(root) -> str:
    """``root`` with a temporary output folder (``.NAME.partial-XXXX``) replaced by the folder it becomes."""
    return str(Path(*[re.sub(r"^\.(.+)\.partial-.*$", r"\1", part) for part in Path(str(root)).parts]))


def dataset_name(root) -> str:
    """The data set's name for a reader: its folder, with the temporary folder an output is built in
    (``.NAME.partial-XXXX``, outputs.atomic_output_dir, e.g. ``rvio2 demo``'s data set) replaced by
    the folder it becomes (``NAME``); prefixed by its parent when the folder's own name says little
    (``dataset``, ``data``, ``mav0``) or the parent was such a temporary folder."""
    parts, partial = [], False
    for part in Path(str(root)).parts:
        m = re.match(r"^\.(.+)\.partial-", part)
        partial |= m is not None
        parts.append(m.group(1) if m else part)
    parts = [x for x in parts if x not in ("/", "", ".")]
    if not parts:
        return str(root)
    name = parts[-1]
    if len(parts) > 1 and (name in ("dataset", "data", "mav0") or partial):
        name = f"{parts[-2]}/{name}"
    return name


def data_summary(dataset) -> dict:
    """What the data set holds: name, root, span of the IMU [s], images, IMU samples, track
    observations, each plugin sensor's measurements (``measurements``), ground truth, and the simulation (truth.json)."""
    out = {"name": dataset_name(dataset.root), "root": final_path(dataset.root)}
    t = np.asarray(dataset.imu.t_ns, dtype=np.int64)
    out["span_s"] = float((t[-1] - t[0]) * 1e-9) if len(t) > 1 else 0.0
    out["imu_samples"] = int(len(t))
    out["images"] = int(len(dataset.images.t_ns)) if dataset.images is not None else 0
    out["track_observations"] = int(len(dataset.tracks.t_ns)) if dataset.tracks is not None else 0
    out["tracks"] = int(len(np.unique(dataset.tracks.feature_id))) if dataset.tracks is not None else 0
    out["measurements"] = {name: int(len(rec.measurements)) for name, rec in dataset.aiding.items()}  # per plugin sensor
    out["groundtruth"] = dataset.groundtruth is not None
    origin_ns, what = timebase.origin(dataset)
    out["time_origin"] = {"what": what, "t_ns": origin_ns,  # every time [s] of diagnosis.json and the figures
                          "after_first_imu_s": (origin_ns - int(t[0])) * 1e-9 if len(t) else 0.0}
    try:  # the measurements inside the IMU's span (summary.json's data_use before a run)
        from ..estimator.coverage import before_run

        out["data_use"] = before_run(dataset, strict=False)
    except (AttributeError, TypeError):  # a data set built by hand without stamps
        pass
    tj = Path(str(dataset.root)) / "truth.json"
    if tj.is_file():
        try:
            t = json.loads(tj.read_text())
            out["simulated"] = {k: t[k] for k in ("trajectory", "duration_s", "seed", "hidden_effects", "generator") if k in t}
        except (ValueError, TypeError):
            pass
    return out


def diagnose(dataset, model: Model, window: int = 15, init: str = "rest", workers: int | None = None,
             options: dict | None = None, truth: dict | None = None, progress: bool = False,
             drift: bool = True) -> Diagnosis:
    """Fit, test every candidate effect, pick the verdict's effect (the first recommended finding
    that no other absorbs) as the "after"; with ``drift``, test that effect and every effect the model
    holds as a constant for drift (diagnosis/drift.py). ``dataset``: a Dataset or its folder."""
    from ..io import as_dataset, check_model

    dataset = as_dataset(dataset)
    check_model(model)
    with shared_pool(workers):  # one pool for the effect tests and the drift test
        return _diagnose(dataset, model, window, init, workers, options, truth, progress, drift)


def _diagnose(dataset, model, window, init, workers, options, truth, progress, drift) -> Diagnosis:
    from ..estimator.run import ate_against_groundtruth
    from .drift import drift_tests, walk_speculation

    walks = walk_speculation(model) if drift else None  # the drift test's fits, started early
    # matplotlib for the report's figures, imported while this process waits for the fits (1–1.5 s that
    # were on the critical path at the end); an import in a thread is safe: a later one waits for it
    threading.Thread(target=pyplot, name="import matplotlib", daemon=True).start()
    cand = run_effect_tests(dataset, model, window, init, workers, options, progress=progress, speculation=walks)
    if truth is None:
        truth = read_truth(dataset.root)
    head = next((t for t in cand.tests if (t.recommended or t.leaves_misfit) and getattr(t, "absorbed_by", None) is None),
                None)
    # a recommended refit that leaves the localized misfit is not the after, unless held drifting it removes it
    after = None if head is None or cand.verdict.startswith("no candidate") else head.name
    a0 = ate_against_groundtruth(cand.base.result, dataset)
    run = {"estimator": "filter", "window": int(window), "init": init, "workers": workers, "options": dict(options or {})}
    drifts, after_fit, after_location = [], None, None
    if drift:
        items = [(n, "held", model, cand.base) for n in model.effects if n not in model.walks and n not in model.drifts]
        if head is not None:
            items.append((head.name, "added", model.with_effect(head.name), cand.refits[head.name]))
        drifts = drift_tests(dataset, items, window, init, workers, options, progress=progress, band=cand.band,
                             precomputed=walks.results)
        if after is None and head is not None:
            t = next((t for t in drifts if t.name == head.name and t.held == "added"), None)
            removed, after_location = drift_removes_misfit(dataset, model, cand, t) if t is not None else (False, None)
            if removed:
                after, after_fit = head.name, t.fit
                cand.unexplained = []
                for x in cand.tests:  # the heads the structure had demoted are recommended again
                    if x.leaves_misfit:
                        x.recommended, x.leaves_misfit = True, False
                cand.verdict = f"add {head.name}"
    a1 = None if after is None else ate_against_groundtruth((after_fit or cand.refits[after]).result, dataset)
    return Diagnosis(str(dataset.root), cand, after, truth, None if a0 is None else float(a0.rmse_m),
                     None if a1 is None else float(a1.rmse_m), data_summary(dataset), run, drifts, after_fit,
                     after_location, shape_of_misfit(dataset, model, cand))


def shape_of_misfit(dataset, model, cand: Candidates) -> dict | None:
    """The shape of what is missing (shape.missing_shape) along the first unexplained location of a residual
    component (else the base fit's first such location); None when the misfit is not localized."""
    from .shape import missing_shape

    if cand.location is None or not cand.location.localized or dataset.images is None:
        return None
    pool = [loc for loc, _, _ in cand.unexplained] + list(cand.location.locations)
    loc = next((x for x in pool if x.component != "excess" and x.coordinate not in ("field",)
                and x.coordinate in ("time", "radius", "row", "speed", "angular_rate", "track_age")), None)
    if loc is None:
        return None
    t_img = np.asarray(dataset.images.t_ns, dtype=float) * 1e-9
    return missing_shape(cand.base, loc, model.nominal.camera, t_img, float(t_img[0]))


def drift_removes_misfit(dataset, model, cand: Candidates, t) -> tuple[bool, object]:
    """Whether the verdict's effect held drifting as the drift test chose (``t.fit``: linear or a walk) removes
    every location of the misfit its constant refit leaves (``cand.unexplained``) and brings the data inside the
    band: then the verdict is that effect, drifting (a camera clock 200 ppm fast: a constant time offset leaves
    an along-motion residual that changes sign over the run). Returns ``(removed, the drifting fit's location)``."""
    from .misfit_location import locate, removes

    if t.kind == "constant" or t.fit is None or not cand.unexplained or cand.location is None:
        return False, None
    camera = model.nominal.camera if dataset.images is not None else None
    t_img = np.asarray(dataset.images.t_ns, dtype=float) * 1e-9 if dataset.images is not None else np.zeros(0)
    t0 = float(t_img[0]) if len(t_img) else float(dataset.imu.t_ns[0]) * 1e-9
    location = locate(t.fit, camera, t_img, t0, cand.alpha)
    if not t.fit.chi2_per_dof_ungated <= cand.band[1]:
        return False, location
    return all(removes(t.fit, loc, camera, t_img, t0, location)[0] for loc, _, _ in cand.unexplained), location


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


def _ate_clause(js: dict) -> str:
    """The ground truth's part of the recommendation rule, in words (effect_tests.ate_worse)."""
    if js.get("ate_m") is None:
        return ""
    from .effect_tests import ATE_ALPHA, ATE_TOLERANCE

    return (f" and, with ground truth, does not make the trajectory worse: a refit whose ATE is more than "
            f"{100 * (ATE_TOLERANCE - 1):.0f} % above the model's, beyond chance (p &lt; {ATE_ALPHA:g}, the two fits' "
            f"pose errors compared block by block over time), is not recommended")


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
        return f"Consistent: no candidate effect is recommended, χ²/dof {chi:.3f} is inside {band}{where}."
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


def groups(tests) -> list[dict]:
    """``[{"head": NAME, "absorbed": [NAME, ...]}]`` for every finding that no other absorbs, in rank order."""
    out = []
    for t in tests:
        if t.finding and getattr(t, "absorbed_by", None) is None and t.error is None:
            out.append({"head": t.name, "recommended": bool(t.recommended),
                        "absorbed": [x.name for x in tests if getattr(x, "absorbed_by", None) == t.name]})
    return out


def _command(command) -> str:
    """The command line of this run (``command`` as given, else ``sys.argv`` with the program as ``rvio2``)."""
    if command is None:
        argv = list(sys.argv)
        if not argv:
            return ""
        if Path(argv[0]).name in ("rvio2", "main.py", "__main__.py"):
            argv[0] = "rvio2"
        command = argv
    return command if isinstance(command, str) else shlex.join(map(str, command))


def _version() -> str:
    from .. import __version__

    try:
        import subprocess

        r = subprocess.run(["git", "-C", str(Path(__file__).resolve().parent), "describe", "--always", "--dirty"],
                           capture_output=True, text=True, timeout=5)
        if r.returncode == 0 and r.stdout.strip():
            return f"{__version__} (git {r.stdout.strip()})"
    except (OSError, ValueError, Exception):  # noqa: BLE001 - no git: the version alone
        pass
    return __version__


def run_metadata(d: Diagnosis, command=None) -> dict:
    m = d.model
    b = d.base.result
    used = float((b.t_ns[-1] - b.t_ns[0]) * 1e-9) if len(b.t_ns) > 1 else 0.0
    run = dict(d.run)
    run.update({"command": _command(command), "version": _version(),
                "estimator_description": ESTIMATOR, "estimated_span_s": used, "estimated_images": int(len(b.t_ns)),
                "pixel_noise_px": float(m.pixel_noise),
                "imu_noise": {"gyro_noise_density": m.imu_noise.gyro_noise_density,
                              "gyro_random_walk": m.imu_noise.gyro_random_walk,
                              "accel_noise_density": m.imu_noise.accel_noise_density,
                              "accel_random_walk": m.imu_noise.accel_random_walk},
                "fits": 1 + len(d.candidates.tests),  # the base and every refit started (run to its end or not)
                "fits_stopped_early": sum(1 for t in d.candidates.tests if t.stopped_at is not None),
                "drift_walks": sum(len(t.densities) for t in d.drift if t.conclusive),
                "seconds": round(d.candidates.seconds, 1),
                "written": datetime.datetime.now().isoformat(timespec="seconds")})
    return run


# ------------------------------------------------------------------------------ diagnosis.json
def diagnosis_json(d: Diagnosis, figures: dict | None = None, camera=None, command=None) -> dict:
    c = d.candidates
    b = d.base
    effects = []
    for t in c.tests:
        e = get_effect(t.name)
        absorbed_by = getattr(t, "absorbed_by", None)
        entry = {"name": t.name, "statistic": _f(t.statistic), "dof": int(t.dof), "p_value": _f(t.p_value),
                 "observable": bool(t.observable), "estimate": list(map(float, t.estimate)),
                 "sigma": list(map(float, t.sigma)),
                 "explanation": explanation(t.name, t.observable, t.finding, absorbed_by=absorbed_by),
                 "params": list(e.params), "units": e.units,
                 "log10_p": _f(t.log10_p), "nominal": list(map(float, t.nominal)),
                 "sigma_ratio": list(map(float, t.sigma_ratio)), "finding": bool(t.finding),
                 "recommended": bool(t.recommended),
                 "absorbed_by": absorbed_by, "absorbed_share": _f(getattr(t, "absorbed_share", None)),
                 "status": status_words(t, c),
                 "predictive_gain": {"all": _f(t.predictive_gain), "second_half": _f(t.predictive_gain_late),
                                     "ate_ratio": _f(t.ate_ratio), "ate_p": _f(getattr(t, "ate_p", None))},
                 "explains_data": bool(t.explains_data), "diverged": bool(t.diverged), "plausible": bool(t.plausible),
                 "leaves_misfit": bool(getattr(t, "leaves_misfit", False)),
                 "likelihood_ratio": {"statistic": _f(t.lr_statistic), "log10_p": _f(t.lr_log10_p),
                                      "common_fraction": _f(t.lr_common_fraction),
                                      **({"withheld": matched_words(t.lr_common_fraction)}
                                         if _few_matched(t.lr_common_fraction) else {})},
                 "refit": {"chi2_per_dof": _f(t.chi2_per_dof_ungated), "chi2_per_dof_gated": _f(t.chi2_per_dof),
                           "gated_fraction": _f(t.gated_fraction), "ate_m": _f(t.ate_m), "seconds": _f(t.seconds)},
                 "error": t.error, "stopped_at": _f(getattr(t, "stopped_at", None)),
                 "misfit_location": ([x.as_json() for x in t.misfit_location.locations]
                                     if getattr(t, "misfit_location", None) is not None else None),
                 "removes": [{"removed": bool(r), "share": _f(sh)} for r, sh in getattr(t, "removes", [])]}
        if t.diverged:
            entry["explanation"] += (" The refit with this effect fits the data worse than the model without it, "
                                     "so the filter diverged: not evidence either way.")
        if not t.plausible and t.error is None:
            entry["explanation"] += (f" Implausible: the estimate is {t.prior_sigmas_from_nominal:.0f} prior σ from the "
                                     "nominal value, beyond what "
                                     "a sensor of this kind shows; the effect most likely absorbs a misfit of another "
                                     "kind (look at the effects ranked above it).")
        if t.finding and not t.recommended and t.error is None and absorbed_by is None:
            entry["explanation"] += f" {status_words(t, c).capitalize()}, so it absorbs a misfit it does not explain."
        if d.truth is not None and t.name in d.truth:
            entry["truth"] = np.asarray(d.truth[t.name], dtype=float).reshape(-1).tolist()
        effects.append(entry)
    out = {"verdict": c.verdict, "model": list(d.model.effects), "held": held_effects(d),
           "chi2_per_dof": _f(b.chi2_per_dof_ungated),
           "consistent": bool(c.consistent), "pixel_noise_px": float(d.model.pixel_noise),
           "effects": effects, "groups": groups(c.tests),
           "noise_tests": [_noise_json(n) for n in c.noise_tests],
           "chi2_per_dof_gated": _f(b.result.chi2_per_dof), "dof": int(b.chi2_ungated[1]),
           "gated_fraction": _f(b.gated_fraction), "ate_m": _f(d.ate_base), "alpha": c.alpha,
           "per_test_threshold": c.threshold, "chi2_band": list(c.band), "observable_ratio": OBSERVABLE_RATIO,
           "skipped": c.skipped, "seconds": round(c.seconds, 1),
           "misfit_location": [x.as_json() for x in c.location.locations] if c.location is not None else [],
           "misfit_location_tests": ({k: v for k, v in c.location.as_json().items() if k != "locations"}
                                     if c.location is not None else None),
           "unexplained": [dict(loc.as_json(), words=loc.words(), nearest=nearest, removed_share=_f(share))
                           for loc, nearest, share in c.unexplained],
           "dataset": dict(d.data) if d.data else {"name": dataset_name(d.dataset_root), "root": final_path(d.dataset_root)},
           "run": run_metadata(d, command)}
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
        from .effect_tests import noise_tests

        out["after"]["noise_tests"] = [_noise_json(n) for n in noise_tests(a, d.model.pixel_noise, c.alpha)]
        loc = d.after_location if d.after_fit is not None else \
            next((t.misfit_location for t in c.tests if t.name == name), None)
        out["after"]["misfit_location"] = [x.as_json() for x in loc.locations] if loc is not None else []
        if d.truth is not None and name in d.truth:
            out["after"]["truth"] = np.asarray(d.truth[name], dtype=float).reshape(-1).tolist()
    out["drift_tests"] = [{"name": t.name, "held": t.held, "drifting": t.drifting, "conclusive": t.conclusive,
                           "kind": t.kind, "rate": t.rate, "rate_sigma": t.rate_sigma,
                           "linear_gain": _f(t.linear_gain), "linear_threshold": _f(t.linear_threshold),
                           "option": t.option, "density": _f(t.density),
                           "units_per_sqrt_s": get_effect(t.name).units, "densities": [_f(q) for q in t.densities],
                           "gains": [_f(g) for g in t.gains], "threshold": _f(t.threshold),
                           "chi2_per_dof_constant": _f(t.constant_chi2_per_dof), "chi2_per_dof_walk": _f(t.walk_chi2_per_dof),
                           "explanation": t.words} for t in d.drift]
    if d.after is not None and any(t.drifting and t.name == d.after_name for t in d.drift):
        t = next(t for t in d.drift if t.name == d.after_name)
        out["after"]["drifting"] = {"kind": t.kind, "density": _f(t.density), "rate": t.rate, "rate_sigma": t.rate_sigma,
                                    "option": t.option}
    if d.shape is not None:
        from .shape import as_json as shape_json

        out["missing_shape"] = shape_json(d.shape)
    out["headline"] = headline(d, out)
    if figures:
        out["figures"] = figures
        out["captions"] = {k: v for k, v in captions(d, out).items() if k in figures}
    return out


def model_options(d: Diagnosis, pixel_measured: bool) -> list[str]:
    """The options of ``rvio2 run`` that hold the model the report's "after" shows (the model itself when
    there is no verdict's effect): every effect as the drift test chose (``--drift``, ``--walk``, else as the
    model holds it), and the pixel σ the fits used when it was measured (``pixel_measured``), to full
    precision, so that the run reproduces the report's fit instead of measuring σ again with another model."""
    chosen = {t.name: t.option for t in d.drift if t.option is not None}
    out = []
    for n in [*d.model.effects, *([d.after_name] if d.after_name else [])]:
        kind = d.model.time_variation(n)
        if n in chosen:
            out.append(chosen[n])
        elif kind == "walk":
            out.append(f"--walk {n}={d.model.walks[n]!r}")
        elif kind == "linear":
            out.append(f"--drift {n}")
        else:
            out.append(f"--with {n}")
    if pixel_measured:
        out.append(f"--pixel-noise {float(d.model.pixel_noise)!r}")
    return out


def _noise_json(n) -> dict:
    return {"name": n.name, "statistic": _f(n.statistic), "p_value": _f(n.p_value), "log10_p": _f(n.log10_p),
            "estimate": _f(n.estimate), "expected": _f(n.expected), "significant": n.significant,
            "explanation": n.explanation}


def held_effects(d) -> list[dict]:
    """The effects the model already holds, as the base fit estimated them (end of the run): name,
    parameters, units, nominal, estimate, σ (and truth when known): the context of the candidates."""
    res = d.candidates.base.result
    out = []
    for name in d.model.effects:
        e = get_effect(name)
        entry = {"name": name, "params": list(e.params), "units": e.units,
                 "nominal": np.asarray(e.nominal_value(d.model.nominal), dtype=float).reshape(-1).tolist(),
                 "estimate": np.asarray(res.effects[name][-1], dtype=float).tolist(),
                 "sigma": np.asarray(res.effect_sigmas[name][-1], dtype=float).tolist()}
        if d.truth is not None and name in d.truth:
            entry["truth"] = np.asarray(d.truth[name], dtype=float).reshape(-1).tolist()
        out.append(entry)
    return out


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


# ------------------------------------------------------------------------------ report.html
def _few_matched(fraction) -> bool:
    """Whether a statistic over the innovations two fits share (the LR, the predictive gain) rests on fewer
    than ``COMPARABLE_FRACTION`` of the base fit's innovations: withheld from the LR column, said at the gain."""
    return fraction is not None and np.isfinite(fraction) and fraction < COMPARABLE_FRACTION


def matched_words(fraction: float) -> str:
    return (f"withheld: only {100 * fraction:.0f} % of the model's innovations have a match in this refit "
            f"(< {100 * COMPARABLE_FRACTION:.0f} %: it processed other landmarks)")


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


def write_diagnosis(out_dir, d: Diagnosis, camera, command=None) -> dict:
    """diagnosis.json, the figures and report.html, atomically (nothing partial on failure).
    ``command``: the command line to record (a string or argv list; default ``sys.argv``)."""
    from ..outputs import atomic_output_dir

    with atomic_output_dir(out_dir) as tmp:
        fits = {"before": d.base}
        if d.after is not None:
            fits[f"after (+{d.after_name})"] = d.after
        row = None
        if camera is not None:  # camera-less: IMU + position
            row = dict(fits)
            for n in ("time_offset", "rolling_shutter"):
                if n in d.candidates.refits and n != d.after_name:
                    row[f"+{n} (refit)"] = d.candidates.refits[n]
        pool = shared_executor()
        if pool is not None:  # the diagnosis's workers render the figures, in two parts of about equal cost
            parts = [pool.submit(figure_part, d, fits, row, camera, tmp, part) for part in FIGURE_PARTS]
            drawn = {k: v for f in parts for k, v in f.result().items()}
        else:
            drawn = figure_part(d, fits, row, camera, tmp, [n for part in FIGURE_PARTS for n in part])
        order = ["effect_tests", "refits", "estimate", "misfit_shape", "drift", *RESIDUAL_FIGURES]  # the report's order
        figs = {n: drawn[n] for n in order if drawn.get(n)}
        for sensor in AIDING_SENSORS:  # each plugin sensor's figures
            figs.update(sensor.figures(fits, tmp))
        if camera is None:
            from .aiding_figures import imu_time_figure

            figs.update(imu_time_figure(fits, tmp))
        js = diagnosis_json(d, figs, camera, command=command)
        (tmp / "diagnosis.json").write_text(json.dumps(js, indent=1))
        (tmp / "report.html").write_text(_html(d, js, figs))
    return js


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


WHERE_LINES = 3  # locations of the misfit the terminal prints (diagnosis.json has all)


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
