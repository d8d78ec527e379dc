"""The diagnosis of one data set and model, and its outputs (CONVENTIONS §6): ``diagnose`` runs it,
``diagnosis_json`` states it, ``write_diagnosis`` writes ``diagnosis.json``, the PNG figures and a one-page
``report.html`` that links them. By job: outcome.py (the ``Diagnosis`` record, the data set's summary),
words.py (its wording), report_figures.py (the report's own figures, their captions), report_html.py
(the page), terminal.py (what ``rvio2 diagnose`` prints), report_checks.py (the page against the JSON).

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
import json
import shlex
import sys
import threading
from pathlib import Path

import numpy as np
from factors.effects import get_effect

from ..estimator.model import Model
from ..sensors import AIDING_SENSORS
from .effect_tests import OBSERVABLE_RATIO, Candidates, run_effect_tests
from .explanations import explanation
from .figures import pyplot
from .outcome import Diagnosis, ESTIMATOR, data_summary, dataset_name, final_path, read_truth
from .pool import shared_executor, shared_pool
from .report_figures import FIGURE_PARTS, captions, figure_part
from .report_html import _html
from .residuals import RESIDUAL_FIGURES
from .residuals import signature
from .words import _f, _few_matched, headline, matched_words, status_words


def diagnose(dataset, model: Model, window: int = 15, init: str = "auto", workers: int | None = None,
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
    from ..options_used import options_record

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
                "tunables": options_record(),  # the tunables that differed from the defaults (--config)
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
                 "not_needed": bool(getattr(t, "not_needed", False)),
                 "excess_removed": _f(getattr(t, "excess_removed", None)),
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
