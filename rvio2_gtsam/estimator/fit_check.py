"""Whether a fit failed: a term whose χ²/dof is far above what its noise model predicts.

A model that misses a small effect leaves χ²/dof a little above 1 (the diagnosis's consistency band,
diagnosis/effect_tests.CHI2_BAND, and its effect tests find what is missing: the eleven simulated effects at
their study magnitudes leave 1.01–6.3 ungated, diagnosis/effect_tests.consistency_band). A fit from a wrong
start, or one that diverged, leaves it far above, or gates out most of its own measurements. Above
``FAILED_CHI2_DOF`` (the accepted terms; or, for the camera, over every landmark tested while more than
``MAX_GATED_FRACTION`` of them are gated out), a fit is reported as failed: a warning, ``"consistent": false`` with the reason in
summary.json, no ±σ for its effects, a non-zero exit of ``rvio2 run`` unless ``--allow-inconsistent``,
and the diagnosis does not test candidates on it.
"""
from __future__ import annotations

import math

FAILED_CHI2_DOF = 5.0  # a term's χ²/dof above this: the fit failed (module docstring)
# The χ² gate hides a failure from the accepted terms' χ²: a filter started 3.7 m/s off (simulated handheld)
# gates out 84.5 % of its landmarks and keeps χ²/dof 1.34 over the rest. A 95 % gate rejects 5 % of a consistent
# fit's: clean simulated handheld runs (8 s, seeds 0–2) 4.9–5.9 %, the real V1_01 (30 s, heavy-tailed tracks)
# 14.2 %; a 1-s clean rest-only run 51 % with χ²/dof 0.997 over all of them (few landmarks). So the camera has
# failed when it gates out more than MAX_GATED_FRACTION and its χ²/dof over every landmark tested exceeds
# FAILED_CHI2_DOF: the estimate does not fit its own measurements.
MAX_GATED_FRACTION = 0.5
MIN_DOF = 20  # terms with fewer residual dimensions are not judged


def failure_reasons(result) -> list[str]:
    """Why the fit of ``result`` (an EstimatorResult) failed; empty when it did not."""
    out = []
    for term, (chi2, dof) in sorted(result.chi2_by_term.items()):
        if dof < MIN_DOF:
            continue
        r = chi2 / dof
        if not math.isfinite(r) or r > FAILED_CHI2_DOF:
            out.append(f"the {term} term's χ²/dof is {r:.3g} (its noise model predicts 1; "
                       f"above {FAILED_CHI2_DOF:g} the fit has failed: a wrong start, a diverged estimate or a "
                       "wrong noise model)")
    from .run import extra_camera_chi2

    cam = extra_camera_chi2(result)
    if cam and cam["gated_fraction"] > MAX_GATED_FRACTION and cam["ungated"] is not None and cam["ungated"] > FAILED_CHI2_DOF:
        out.append(f"the camera's χ² gate rejected {100 * cam['gated_fraction']:.0f} % of the landmarks (above "
                   f"{100 * MAX_GATED_FRACTION:.0f} %: the estimate does not fit its own measurements; χ²/dof over all "
                   f"{cam['ungated']:.3g})")
    return out
