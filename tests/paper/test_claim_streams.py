"""A claim's id is unique and keys its own random streams, by kind and number.

The bootstrap of every check of every claim draws from its own stream: a claim ``M1`` of the
mapping experiments never draws what ``C01`` of the paper's section V draws, a duplicate id is
refused when the sheet is imported (or a plug-in registers one), and a claim's stream keys cannot
be any other key of the stream table (scenario, filter chunks) for any trial or filter.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from csfilter import _streams
from csfilter.paper import claims as sheet
from csfilter.paper.claims import Check, Claim


def _every_check() -> list[tuple[str, int]]:
    return [(c.id, j) for c in (*sheet.CLAIMS, *sheet.MAP_CLAIMS) for j in range(len(c.checks))]


def test_every_check_of_every_claim_has_a_key_of_its_own() -> None:
    keys = [_streams.claim_key(cid, j) for cid, j in _every_check()]
    assert len(set(keys)) == len(keys)
    # the kinds draw apart: M1's first check is not C01's
    a = _streams.claim_rng(0, "C01", 0).integers(0, 2**62, 4)
    b = _streams.claim_rng(0, "M1", 0).integers(0, 2**62, 4)
    assert not np.array_equal(a, b)
    # the paper's claims keep their keys (claim number, check number)
    assert _streams.claim_key("C07", 3) == (7, 3)
    assert _streams.claim_key("M2", 1) == (2, 1, _streams.CLAIM, _streams.CLAIM_KINDS.index("M"))


def test_no_claim_key_is_a_key_of_the_scenario_or_the_filters() -> None:
    claim_keys = {_streams.claim_key(cid, j) for cid, j in _every_check()}
    # every key the scenario and the filters use, for 300 trials, every registered filter and model,
    # every purpose and 20 particle chunks
    others: set[tuple[int, ...]] = set()
    for trial in range(300):
        others |= {(trial, _streams.SCENARIO, purpose) for purpose in (_streams.OBS, _streams.FT)}
        for f, m in itertools.product(range(1, 12), range(2)):
            others |= {(trial, f, m, p) for p in range(4)}
            others |= {(trial, f, m, _streams.NOISE, c) for c in range(20)}
    assert not claim_keys & others


def test_a_duplicate_claim_id_is_refused_with_what_to_do(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sheet, "CLAIMS", sheet.CLAIMS)  # restored after the test
    monkeypatch.setattr(sheet, "MAP_CLAIMS", sheet.MAP_CLAIMS)
    c03 = next(c for c in sheet.CLAIMS if c.id == "C03")
    again = Claim("C03", "Fig. 4", "another statement", "another reading", (), (), (), ())
    with pytest.raises(ValueError, match=r"claim id 'C03' is declared twice.*next free number"):
        sheet.register(again)
    with pytest.raises(ValueError, match="declared twice"):
        sheet.check_ids((*sheet.CLAIMS, c03))
    with pytest.raises(ValueError, match=r"must be a kind \(C, M\) followed by a number"):
        Claim("X1", "", "", "", (), (), (), ())
    # a new id joins its kind's list, after the declared ones
    new = Claim(
        "M9",
        "map",
        "s",
        "r",
        ("wall_error",),
        ("nipf/rigid",),
        ("map_virtual",),
        (Check("mean", "wall_error", "nipf/rigid", "<=", 1.0, exp="map_virtual"),),
    )
    assert sheet.register(new) is new and sheet.MAP_CLAIMS[-1] is new and new not in sheet.CLAIMS
