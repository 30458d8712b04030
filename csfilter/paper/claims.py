"""The one sheet fixed before any result is seen: the paper's claims and the thresholds that judge them.

Every claim of the paper's section V (:data:`CLAIMS`) and of the mapping experiments
(:data:`MAP_CLAIMS`) is a :class:`Claim`: the paper's words, how they are read as a checkable
statement, and its :class:`Check` s, each comparing a statistic over trials with a threshold
from :data:`THRESHOLDS`. The thresholds follow from the meaning of each claim and are never
adjusted to make a claim pass; a change here is a change of what the reproduction asserts.
How the checks are computed is :mod:`csfilter.paper.verdicts`; what they run on is
:mod:`csfilter.paper.experiments`.

The mapping claims' thresholds follow from their meaning too (the convergence width, the nominal
coverage less the binomial spread of 30 trials), but which filters they name was written after
exploratory runs of this engine: they record what it does, so that a change that breaks it shows.

It is one file of some 600 lines on purpose: the sheet is read, reviewed and changed as a whole
(every claim beside the thresholds that judge it), and a claim is data, not code.

One job: this file is the sheet of claims and thresholds; it is long because every claim carries the
paper's words and their reading beside its checks.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from .._streams import claim_id
from ..metrics import MAP_METRICS, METRICS
from ..params import MODEL_NAMES, Params
from ..variants import PAPER_FILTERS

__all__ = [
    "ALL_PAIRS",
    "BOOTSTRAP_RESAMPLES",
    "CLAIMS",
    "DERIVED",
    "MAP_CLAIMS",
    "THRESHOLDS",
    "YARDSTICK",
    "B",
    "Check",
    "Claim",
    "P",
    "V",
    "check_ids",
    "physical_claims",
    "register",
]


V, P = "virtual", "physical-like"
ALL_PAIRS: tuple[str, ...] = tuple(f"{f}/{m}" for f in PAPER_FILTERS for m in MODEL_NAMES)

# --------------------------------------------------------------------------- thresholds
# Fixed from the meaning of each claim before any result was looked at (see the module docstring
# and claims.md); never adjusted to make a claim pass.
THRESHOLDS: dict[str, tuple[float, str]] = {
    "onset_window": (
        0.010,
        "s: a confidence rise 'very close to the actual contact' is its first crossing of the "
        "detection threshold within ±10 ms (5 steps, ~3 mm of travel at the approach speed) of the onset",
    ),
    "near_fraction": (0.9, "fraction of trials that must rise near the onset for 'every filter rises near contact'"),
    "high_confidence": (0.8, "mean post-contact confidence that counts as 'high' / 'consistent'"),
    "low_confidence": (0.6, "mean post-contact confidence at or below which the confidence has 'dropped'"),
    "better_margin": (0.2, "paired difference of mean post-contact confidence for 'significantly better'"),
    "gentle_margin": (0.1, "paired gain of NSPF/PJPF's post-contact confidence from the compliant model"),
    "accept_fraction": (
        0.8,
        "fraction of trials with an acceptable contact prediction (rise near the onset and "
        "post-contact confidence ≥ high_confidence) for a filter to be 'acceptable'",
    ),
    "track_factor": (
        2.0,
        "'performs very similarly' to the Kalman filter: pre-contact RMSE at most this factor times Kalman's",
    ),
    "diverge_sigmas": (4.0, "'diverges': pre-contact RMSE at least this many observation-noise σ_o"),
    "track_sigmas": (1.0, "'tracks': pre-contact RMSE at most this many σ_o (no worse than the raw observations)"),
    "diverge_factor": (3.0, "SIR's pre-contact RMSE over another filter's for 'SIR diverges while the others do not'"),
    "far_ahead": (0.020, "s: an early alarm at least this long before the onset is 'far ahead' (10 steps)"),
    "alarm_fraction": (0.8, "fraction of trials with an early alarm for 'SIR predicts contact early'"),
    "few_fraction": (0.1, "× N: at most this many distinct particles is 'collapsed to few particles'"),
    "slight_brier": (0.05, "a Brier-score difference at most this large is 'slightly better' / 'not very different'"),
    "trend_rho": (-0.9, "Spearman ρ of the mean against the swept value at most this for 'decreases with'"),
    "map_error": (0.001, "m: a mean wall error at the end at most this (the convergence width) is 'accurate'"),
    "map_coverage": (
        0.8,
        "fraction of trials whose 90 % interval holds the true wall at the end for an 'honest' "
        "interval (nominal 0.9; 0.8 allows the binomial spread of 30 trials, ±0.055, twice)",
    ),
    "map_converged": (
        0.8,
        "fraction of trials in which the map converges (90 % interval narrower than the width "
        "and holding the truth) for 'converges'",
    ),
    "collapse_coverage": (
        0.5,
        "a 90 % interval holding the truth in fewer than this fraction of trials has "
        "'collapsed' or is 'biased beyond its interval'",
    ),
}


def _thr(name: str) -> float:
    return THRESHOLDS[name][0]


# --------------------------------------------------------------------------- filters against baselines
# How "csfilter reproduce" compares every filter with the detectors a practitioner tries first
# (:mod:`csfilter.paper.yardstick`), fixed before any comparison was seen: the scores, the budget,
# the interval and what each verdict means. Never adjusted to make a filter win or lose.
YARDSTICK: dict[str, tuple[float | str, str]] = {
    "primary": (
        "recall_at_budget",
        "the primary score: the mean of the touch-down and lift-off recall (over the types the truth holds) at the "
        "lane's operating point, the threshold of its ROC grid with the highest mean recall among those with at "
        "most false_alarm_budget false alarms per second (mean over trials); a lane with more false alarms at "
        "every threshold of its grid scores 0; higher is better",
    ),
    "false_alarm_budget": (1.0, "false alarms per second (touch-downs and lift-offs together) at the operating point"),
    "secondary": ("brier", "the second score: the Brier score of the contact confidence; lower is better"),
    "interval": (
        0.95,
        "a filter is 'better' or 'worse' than the best baseline when the paired bootstrap percentile interval "
        "(this level, over trials: every lane sees the same sensor data) of its per-trial difference to that "
        "baseline excludes 0, and 'equal within Monte-Carlo error' when it holds 0",
    ),
    "best_baseline": (
        "highest mean",
        "the best baseline of a scenario is the one with the best mean of the score over the scored trials (ties: "
        "the earlier in the registry), chosen per score: the comparison is with the strongest competitor",
    ),
}
# The bootstrap of scenario s, check l draws from csfilter._streams.yardstick_rng (key (1000 + s, l)).


BOOTSTRAP_RESAMPLES = 2000

# Metrics derived here from the engine's per-trial metrics: name → (unit, label).
DERIVED: dict[str, tuple[str, str]] = {
    "near_onset": ("", "first crossing within ±10 ms of the onset (fraction)"),
    "acceptable": ("", "acceptable prediction: near onset, post conf. ≥ 0.8 (fraction)"),
    "acceptable_events": ("", "every touch-down and lift-off detected within ±10 ms, no false one (fraction)"),
    "distinct_at_onset": ("", "distinct particle states (x, v, δ_prev) just before the true onset"),
    "lineages_at_onset": ("", "distinct lineages (initial particles with a descendant) just before the true onset"),
    "wall_converged": ("", "map converged after the onset (fraction of trials)"),
}
# Display scale and unit per metric (SI → readable).
_DISPLAY: dict[str, tuple[float, str]] = {
    "rmse_pos_pre": (1e3, "mm"),
    "rmse_pos": (1e3, "mm"),
    "rmse_obs": (1e3, "mm"),
    "rmse_vel_pre": (1e3, "mm/s"),
    "detection_delay": (1e3, "ms"),
    "false_alarm_lead": (1e3, "ms"),
    "touch_delay_mean": (1e3, "ms"),
    "touch_delay_median": (1e3, "ms"),
    "lift_delay_mean": (1e3, "ms"),
    "lift_delay_median": (1e3, "ms"),
    "false_touch_rate": (1.0, "/s"),
    "false_lift_rate": (1.0, "/s"),
    "wall_error": (1e3, "mm"),
    "wall_std": (1e3, "mm"),
    "wall_width90": (1e3, "mm"),
    "wall_rmse_post": (1e3, "mm"),
    "wall_converge_time": (1e3, "ms"),
}


def _metric_label(m: str) -> str:
    return (DERIVED.get(m) or METRICS.get(m) or MAP_METRICS.get(m) or ("", m))[1]


def _fmt(value: float | None, metric: str) -> str:
    if value is None or not math.isfinite(value):
        return "–"
    scale, unit = _DISPLAY.get(metric, (1.0, ""))
    v = value * scale
    s = f"{v:.3g}" if abs(v) < 1e4 else f"{v:.3e}"
    return f"{s} {unit}".rstrip()


# --------------------------------------------------------------------------- claims
@dataclass(frozen=True)
class Check:
    """One comparison. kind: ``mean`` (of a), ``diff`` (mean of a − b, paired within an
    experiment), ``ratio`` (mean a / mean b) or ``trend`` (Spearman ρ of a's mean against a
    sweep's values). The threshold is ``threshold`` × the experiment's parameter ``per`` if given."""

    kind: str
    metric: str
    a: str
    op: str
    threshold: float
    b: str | None = None
    exp: str = V
    exp_b: str | None = None
    per: str | None = None
    sweep: str | None = None

    def describe(self, thr: float) -> str:
        ea = "" if self.kind == "trend" else f" [{self.exp}]"
        eb = f" [{self.exp_b}]" if self.exp_b and self.exp_b != self.exp else ""
        unit_thr = _fmt(thr, self.metric) if self.kind in ("mean", "diff") else f"{thr:g}"
        per = f" (= {self.threshold:g} × {self.per})" if self.per else ""
        if self.kind == "mean":
            return f"mean {self.metric} of {self.a}{ea} {self.op} {unit_thr}{per}"
        if self.kind == "diff":
            paired = "paired " if (self.exp_b or self.exp) == self.exp else ""
            return f"{paired}mean difference {self.metric}: {self.a}{ea} − {self.b}{eb} {self.op} {unit_thr}{per}"
        if self.kind == "ratio":
            return f"mean {self.metric} of {self.a}{ea} / mean of {self.b}{eb} {self.op} {unit_thr}{per}"
        return f"Spearman ρ of mean {self.metric} of {self.a} against {self.sweep} {self.op} {unit_thr}"


@dataclass(frozen=True)
class Claim:
    """A qualitative finding of the paper as a checkable statement.

    ``id`` is its kind and number (``C07``: the paper's section V, judged on its experiments;
    ``M2``: the mapping experiments); it names the claim everywhere and keys the random streams
    of its bootstrap (:func:`csfilter._streams.claim_key`), so it must be unique (:func:`check_ids`).
    """

    id: str
    figure: str
    statement: str
    reading: str
    metrics: tuple[str, ...]
    pairs: tuple[str, ...]
    experiments: tuple[str, ...]
    checks: tuple[Check, ...]
    sweeps: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        claim_id(self.id)  # a kind and a number, or a clear error

    @property
    def kind(self) -> str:
        """``C`` or ``M``: which list the claim belongs to and which streams it draws."""
        return claim_id(self.id)[0]


def _m(metric: str, a: str, op: str, thr: float, exp: str, per: str | None = None) -> Check:
    return Check("mean", metric, a, op, thr, exp=exp, per=per)


def _d(metric: str, a: str, b: str, op: str, thr: float, exp: str, exp_b: str | None = None) -> Check:
    return Check("diff", metric, a, op, thr, b=b, exp=exp, exp_b=exp_b)


def _r(metric: str, a: str, b: str, op: str, thr: float, exp: str) -> Check:
    return Check("ratio", metric, a, op, thr, b=b, exp=exp)


_NOT_SIR = tuple(p for p in ALL_PAIRS if not p.startswith("sir/"))
_SIR = ("sir/rigid", "sir/compliant")
_CONTACT_METRICS = (
    "post_confidence",
    "off_confidence",
    "near_onset",
    "detection_delay",
    "false_alarm",
    "false_alarm_lead",
    "drops",
    "brier",
)
_EVENT_METRICS = (
    "touch_recall",
    "touch_precision",
    "touch_delay_median",
    "lift_events",
    "lift_recall",
    "lift_precision",
    "false_touch_rate",
    "false_lift_rate",
    "state_accuracy",
)

CLAIMS: tuple[Claim, ...] = (
    Claim(
        "C01",
        "Fig. 3",
        "“All filtering methods perform very similarly on tracking tasks in the virtual experiments” "
        "(and are compared to Kalman filters in the linear tracking stage).",
        "With zero-mean F/T noise every filter's pre-contact position RMSE is within a factor "
        f"{_thr('track_factor'):g} of the Kalman filter's (ratio of means, paired over trials).",
        ("rmse_pos_pre", "rmse_vel_pre"),
        (*ALL_PAIRS, "kalman"),
        (V,),
        tuple(_r("rmse_pos_pre", p, "kalman", "<=", _thr("track_factor"), V) for p in ALL_PAIRS),
    ),
    Claim(
        "C02",
        "Fig. 4",
        "“In the physical experiments, SIR diverge[s] from the actual trajectory soon after tracking starts … "
        "because the F/T sensor readings … have a non-zero mean Gaussian noise.”",
        f"Under the biased sensor SIR's pre-contact RMSE is at least {_thr('diverge_sigmas'):g} σ_o "
        "(it no longer follows the observations).",
        ("rmse_pos_pre", "rmse_vel_pre"),
        (*ALL_PAIRS, "kalman"),
        (P,),
        tuple(_m("rmse_pos_pre", p, ">=", _thr("diverge_sigmas"), P, per="obs_noise") for p in _SIR),
        ("ft_bias",),
    ),
    Claim(
        "C03",
        "Fig. 4",
        "“… while other filtering methods perform similarly” (NIPF, NSPF, PJPF, FSPF keep tracking under the "
        "biased sensor).",
        f"Each non-SIR filter's pre-contact RMSE under the biased sensor is at most {_thr('track_sigmas'):g} σ_o, "
        f"and SIR's is at least {_thr('diverge_factor'):g}× theirs (same model, paired).",
        ("rmse_pos_pre", "rmse_obs"),
        (*ALL_PAIRS, "kalman"),
        (P,),
        tuple(_m("rmse_pos_pre", p, "<=", _thr("track_sigmas"), P, per="obs_noise") for p in _NOT_SIR)
        + tuple(_r("rmse_pos_pre", f"sir/{p.split('/')[1]}", p, ">=", _thr("diverge_factor"), P) for p in _NOT_SIR),
        ("input_noise", "ft_bias"),
    ),
    Claim(
        "C04",
        "Fig. 4",
        "“The degeneracy of the particle filter happens and all particles except one particle die” (SIR under "
        "the biased sensor).",
        f"Just before the onset SIR holds at most {_thr('few_fraction'):g}·N distinct particle states under the "
        "biased sensor, and fewer than in the virtual experiment.",
        ("distinct_at_onset", "min_ess", "rmse_pos_pre"),
        _SIR,
        (P, V),
        tuple(_m("distinct_at_onset", p, "<=", _thr("few_fraction"), P, per="particles") for p in _SIR)
        + tuple(_d("distinct_at_onset", p, p, "<", 0.0, P, V) for p in _SIR),
    ),
    Claim(
        "C05",
        "Figs. 7–8",
        "“SIR particle filter predict[s] contact far ahead of actual contact as a result of the divergence.”",
        f"Under the biased sensor SIR's confidence crosses the detection threshold more than the event window "
        f"(±{1e3 * _thr('onset_window'):g} ms) before the onset in ≥ {_thr('alarm_fraction'):g} of the trials, its "
        f"first crossing on average ≥ {1e3 * _thr('far_ahead'):g} ms early.",
        ("false_alarm", "false_alarm_any", "false_alarm_lead"),
        ALL_PAIRS,
        (P,),
        tuple(_m("false_alarm", p, ">=", _thr("alarm_fraction"), P) for p in _SIR)
        + tuple(_m("false_alarm_lead", p, ">=", _thr("far_ahead"), P) for p in _SIR),
        ("ft_bias", "approach_speed"),
    ),
    Claim(
        "C06",
        "Figs. 5–6",
        "“In the virtual experiments all the filtering methods show a boost of the contact confidence very "
        "close to the actual contact.”",
        f"For every filter and model, the first crossing of the detection threshold lies within "
        f"±{1e3 * _thr('onset_window'):g} ms of the true onset in ≥ {_thr('near_fraction'):g} of the trials.",
        ("near_onset", "detection_delay", "false_alarm", "false_alarm_lead"),
        ALL_PAIRS,
        (V,),
        tuple(_m("near_onset", p, ">=", _thr("near_fraction"), V) for p in ALL_PAIRS),
    ),
    Claim(
        "C07",
        "Fig. 5",
        "Rigid model: NIPF and FSPF keep a high contact confidence after contact, while the vibration "
        "“explains the major drop of contact confidence for NSPF and PJPF”.",
        f"Virtual, rigid: mean post-contact confidence ≥ {_thr('high_confidence'):g} for NIPF and FSPF and ≤ "
        f"{_thr('low_confidence'):g} for NSPF and PJPF.",
        _CONTACT_METRICS,
        ALL_PAIRS,
        (V,),
        (
            _m("post_confidence", "nipf/rigid", ">=", _thr("high_confidence"), V),
            _m("post_confidence", "fspf/rigid", ">=", _thr("high_confidence"), V),
            _m("post_confidence", "nspf/rigid", "<=", _thr("low_confidence"), V),
            _m("post_confidence", "pjpf/rigid", "<=", _thr("low_confidence"), V),
        ),
    ),
    Claim(
        "C08",
        "Fig. 5",
        "“NIPF and FSPF perform significantly better than NSPF and PJPF in the rigid body model case.”",
        f"Virtual, rigid: the paired difference of mean post-contact confidence, NIPF or FSPF minus NSPF or "
        f"PJPF, is ≥ {_thr('better_margin'):g}.",
        ("post_confidence",),
        ALL_PAIRS,
        (V,),
        tuple(
            _d("post_confidence", f"{a}/rigid", f"{b}/rigid", ">=", _thr("better_margin"), V)
            for a in ("nipf", "fspf")
            for b in ("nspf", "pjpf")
        ),
    ),
    Claim(
        "C09",
        "Figs. 5–6",
        "“SIR particle filter with rigid body model as well as SIR particle filter, NIPF and FSPF with compliant "
        "body model show consistence of the contact confidence.”",
        f"Virtual: mean post-contact confidence ≥ {_thr('high_confidence'):g} for SIR/rigid, SIR/compliant, "
        "NIPF/compliant and FSPF/compliant.",
        _CONTACT_METRICS,
        ALL_PAIRS,
        (V,),
        tuple(
            _m("post_confidence", p, ">=", _thr("high_confidence"), V)
            for p in ("sir/rigid", "sir/compliant", "nipf/compliant", "fspf/compliant")
        ),
        ("stiffness_virtual",),
    ),
    Claim(
        "C10",
        "Figs. 5–6",
        "“In the compliant body model, however, the particles are moved back to the boundary ‘gently’ by the "
        "compliant constraint” (NSPF and PJPF lose less confidence than with the rigid model).",
        f"Virtual: NSPF's and PJPF's mean post-contact confidence is ≥ {_thr('gentle_margin'):g} higher with the "
        "compliant model than with the rigid one (paired).",
        ("post_confidence", "drops"),
        ALL_PAIRS,
        (V,),
        tuple(
            _d("post_confidence", f"{f}/compliant", f"{f}/rigid", ">=", _thr("gentle_margin"), V)
            for f in ("nspf", "pjpf")
        ),
        ("stiffness_virtual",),
    ),
    Claim(
        "C11",
        "Figs. 7–8",
        "“For the physical experiments … only FSPF and NIPF give acceptable contact prediction.”",
        f"Under the biased sensor, a trial's prediction is acceptable when its first threshold crossing is within "
        f"±{1e3 * _thr('onset_window'):g} ms of the onset and its post-contact confidence is ≥ "
        f"{_thr('high_confidence'):g}. NIPF and FSPF (both models) are acceptable in ≥ "
        f"{_thr('accept_fraction'):g} of the trials; SIR, NSPF and PJPF in fewer.",
        ("acceptable", *_CONTACT_METRICS),
        ALL_PAIRS,
        (P,),
        tuple(
            _m("acceptable", p, ">=", _thr("accept_fraction"), P)
            for p in ALL_PAIRS
            if p.split("/")[0] in ("nipf", "fspf")
        )
        + tuple(
            _m("acceptable", p, "<", _thr("accept_fraction"), P)
            for p in ALL_PAIRS
            if p.split("/")[0] not in ("nipf", "fspf")
        ),
        ("input_noise", "ft_bias", "stiffness_physical", "truth_damping", "approach_speed"),
    ),
    Claim(
        "C12",
        "Figs. 7–8",
        "“The rigid body model and compliant body model do not perform very differently and the compliant "
        "body model performs slightly better.”",
        f"Under the biased sensor, for NIPF and FSPF: the paired Brier score difference rigid − compliant is > 0 "
        f"(compliant better) and ≤ {_thr('slight_brier'):g} (not very different).",
        ("brier", "post_confidence", "acceptable"),
        ALL_PAIRS,
        (P,),
        tuple(_d("brier", f"{f}/rigid", f"{f}/compliant", ">", 0.0, P) for f in ("nipf", "fspf"))
        + tuple(_d("brier", f"{f}/rigid", f"{f}/compliant", "<=", _thr("slight_brier"), P) for f in ("nipf", "fspf")),
        ("input_noise", "stiffness_physical", "truth_damping", "approach_speed"),
    ),
    Claim(
        "C13",
        "Figs. 7–8",
        "“Even though SIR particle filter makes bad contact prediction, its behavior shows that the compliant "
        "body model makes the contact prediction smoother than the rigid body model.”",
        "Under the biased sensor, SIR's total variation of the confidence Σ|Δc| over the run is larger with the "
        "rigid model than with the compliant one (paired difference > 0).",
        ("tv_confidence", "drops"),
        ALL_PAIRS,
        (P,),
        (_d("tv_confidence", "sir/rigid", "sir/compliant", ">", 0.0, P),),
        ("truth_damping", "approach_speed"),
    ),
    Claim(
        "C14",
        "Sec. V-A",
        "“The noise level needs to be picked carefully … lower noise level will favor the state transition model "
        "and higher noise level will favor the observation model.”",
        f"Across the σ_ε sweep (biased sensor), NIPF's RMS distance to the observations decreases with σ_ε "
        f"(Spearman ρ of the means ≤ {_thr('trend_rho'):g}), for both models.",
        ("rmse_obs",),
        ("nipf/rigid", "nipf/compliant"),
        (P,),
        tuple(
            Check("trend", "rmse_obs", p, "<=", _thr("trend_rho"), exp=P, sweep="input_noise")
            for p in ("nipf/rigid", "nipf/compliant")
        ),
        ("input_noise",),
    ),
    Claim(
        "C15",
        "Figs. 7–8",
        "C11 scored on every contact event: “only FSPF and NIPF give acceptable contact prediction”.",
        f"As C11, but a trial is acceptable when its detected contact state follows the truth up to the event "
        f"window (±{1e3 * _thr('onset_window'):g} ms): every true touch-down and lift-off is matched by a threshold "
        f"crossing and every crossing by a true event. NIPF and FSPF (both models) are acceptable in ≥ "
        f"{_thr('accept_fraction'):g} of the trials; SIR, NSPF and PJPF in fewer.",
        ("acceptable_events", *_EVENT_METRICS),
        ALL_PAIRS,
        (P,),
        tuple(
            _m("acceptable_events", p, ">=", _thr("accept_fraction"), P)
            for p in ALL_PAIRS
            if p.split("/")[0] in ("nipf", "fspf")
        )
        + tuple(
            _m("acceptable_events", p, "<", _thr("accept_fraction"), P)
            for p in ALL_PAIRS
            if p.split("/")[0] not in ("nipf", "fspf")
        ),
        ("input_noise", "ft_bias", "truth_damping", "approach_speed"),
    ),
)
# The event-window threshold is the engine's default event window: one number, in one place each.
assert THRESHOLDS["onset_window"][0] == Params().event_window


_MAP_METRICS = (
    "wall_error",
    "wall_std",
    "wall_cover50",
    "wall_cover90",
    "wall_converged",
    "wall_converge_time",
    "final_unique",
)
MAP_CLAIMS: tuple[Claim, ...] = (
    Claim(
        "M1",
        "map",
        "With a correct model the wall is estimated accurately and with an honest uncertainty.",
        f"Correct model (rigid wall, zero-mean noise): SIR, NIPF and FSPF with the rigid model end with a mean "
        f"wall error ≤ {1e3 * _thr('map_error'):g} mm, their 90 % interval holds the truth in ≥ "
        f"{_thr('map_coverage'):g} of the trials and the map converges in ≥ {_thr('map_converged'):g}.",
        _MAP_METRICS,
        tuple(f"{f}/rigid" for f in PAPER_FILTERS),
        ("map_virtual",),
        tuple(
            c
            for f in ("sir", "nipf", "fspf")
            for c in (
                _m("wall_error", f"{f}/rigid", "<=", _thr("map_error"), "map_virtual"),
                _m("wall_cover90", f"{f}/rigid", ">=", _thr("map_coverage"), "map_virtual"),
                _m("wall_converged", f"{f}/rigid", ">=", _thr("map_converged"), "map_virtual"),
            )
        ),
    ),
    Claim(
        "M2",
        "map",
        "A static parameter only copied by resampling degenerates (the naive augmented filter).",
        f"Naive filter, correct model: NIPF/rigid ends with at most {_thr('few_fraction'):g}·N distinct walls and its "
        f"90 % interval holds the truth in fewer than {_thr('collapse_coverage'):g} of the trials.",
        _MAP_METRICS,
        ("nipf/rigid", "fspf/rigid"),
        ("map_naive",),
        (
            _m("final_unique", "nipf/rigid", "<=", _thr("few_fraction"), "map_naive", per="particles"),
            _m("wall_cover90", "nipf/rigid", "<", _thr("collapse_coverage"), "map_naive"),
        ),
    ),
    Claim(
        "M3",
        "map",
        "Under a biased F/T sensor, the filters that keep tracking the palm still map the wall; the "
        "ones that drift put it in the wrong place.",
        f"Biased sensor (+1 N), rigid wall: NSPF and PJPF (rigid) end within {1e3 * _thr('map_error'):g} mm of the "
        "true wall; SIR, NIPF and FSPF (rigid, σ_ε = 0.5 N) do not.",
        _MAP_METRICS,
        ALL_PAIRS,
        ("map_bias",),
        tuple(_m("wall_error", f"{f}/rigid", "<=", _thr("map_error"), "map_bias") for f in ("nspf", "pjpf"))
        + tuple(_m("wall_error", f"{f}/rigid", ">", _thr("map_error"), "map_bias") for f in ("sir", "nipf", "fspf")),
    ),
    Claim(
        "M4",
        "map",
        "A wrong known stiffness biases the compliant filters' wall beyond their own uncertainty.",
        f"Compliant wall (K = 1e5 N/m), the filters' K = 1e4 N/m: every compliant filter's 90 % interval holds the "
        f"true wall in fewer than {_thr('collapse_coverage'):g} of the trials.",
        _MAP_METRICS,
        tuple(f"{f}/compliant" for f in PAPER_FILTERS),
        ("map_compliance",),
        tuple(
            _m("wall_cover90", f"{f}/compliant", "<", _thr("collapse_coverage"), "map_compliance")
            for f in PAPER_FILTERS
        ),
    ),
    Claim(
        "M5",
        "map",
        "Estimating K and C with the wall makes the compliant map accurate, and with enough particles honest.",
        f"Compliant wall, K and C estimated: NIPF/compliant ends within {1e3 * _thr('map_error'):g} mm with 150 "
        f"particles, and with 1000 particles its 90 % interval holds the truth in ≥ {_thr('map_coverage'):g} of "
        "the trials.",
        (*_MAP_METRICS, "stiffness_error", "stiffness_cover90"),
        tuple(f"{f}/compliant" for f in PAPER_FILTERS),
        ("map_compliance_kc", "map_compliance_kc_1000"),
        (
            _m("wall_error", "nipf/compliant", "<=", _thr("map_error"), "map_compliance_kc"),
            _m("wall_error", "nipf/compliant", "<=", _thr("map_error"), "map_compliance_kc_1000"),
            _m("wall_cover90", "nipf/compliant", ">=", _thr("map_coverage"), "map_compliance_kc_1000"),
        ),
    ),
)


def check_ids(claims: Iterable[Claim]) -> None:
    """Refuse two claims of one id (each id keys its own random streams and its own rows)."""
    seen: dict[str, Claim] = {}
    for c in claims:
        if c.id in seen:
            raise ValueError(
                f"claim id {c.id!r} is declared twice ({seen[c.id].figure!r}: {seen[c.id].reading[:60]!r}… and "
                f"{c.figure!r}: {c.reading[:60]!r}…); give the new claim the next free number of its kind"
            )
        seen[c.id] = c


check_ids((*CLAIMS, *MAP_CLAIMS))


def register(claim: Claim) -> Claim:
    """Add ``claim`` (a plug-in's or a test's) to :data:`CLAIMS` (kind C) or :data:`MAP_CLAIMS`
    (kind M), after the declared ones; an id already taken is refused. ``csfilter reproduce``
    judges it with the others, on its own random streams."""
    global CLAIMS, MAP_CLAIMS
    check_ids((*CLAIMS, *MAP_CLAIMS, claim))
    if claim.kind == "M":
        MAP_CLAIMS = (*MAP_CLAIMS, claim)
    else:
        CLAIMS = (*CLAIMS, claim)
    return claim


B = "physical-like-bouncing"


def physical_claims() -> tuple[str, ...]:
    """The ids of the claims judged on the physical-like experiment (and over the grid)."""
    return tuple(c.id for c in CLAIMS if P in c.experiments)
