"""Matching the true contact events of one direction to the filter's crossings, online.

A *true event* is a row where the true contact flag changes: a touch-down (out → in) or a lift-off
(in → out). A *crossing* is a row where the filter's detected state (confidence ≥ θ) changes the
same way. Before row 1 both count as out of contact. Each true event is matched to the earliest
still unmatched crossing of its type within ±W of it (events taken in time order; a crossing
matches at most one event).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .._types import F64

__all__ = ["EventMatcher"]


class EventMatcher:
    """Online matching of true events to the filter's crossings of one type, per trial.

    Feed rows in time order with :meth:`add` (events and crossings of a block, any block size).
    Each true event is matched to the earliest unmatched crossing within ±``window`` rows; a
    crossing that arrives while an event waits is matched to the oldest waiting one. Only items
    of the last ``window`` rows are kept (one queue per trial is non-empty at a time), so the
    state is bounded and the outcome does not depend on how the rows were split into blocks.
    Unmatched crossings are counted by the true contact state at their row.
    """

    def __init__(self, trials: int, window: int):
        self.window = window
        self.events = np.zeros(trials, np.int64)
        self.crossings = np.zeros(trials, np.int64)
        self.delays: list[list[int]] = [[] for _ in range(trials)]  # rows, crossing − event
        self._false = np.zeros((trials, 2), np.int64)  # unmatched crossings [out of, in] contact
        self._waiting_events: list[list[int]] = [[] for _ in range(trials)]
        self._waiting_crossings: list[list[tuple[int, bool]]] = [[] for _ in range(trials)]

    def add(
        self,
        event_rows: NDArray[np.int64],
        crossing_rows: list[NDArray[np.int64]],
        crossing_in_contact: list[NDArray[np.bool_]],
    ) -> None:
        """event_rows (E,): rows of true events (the same for every trial); per trial, the rows of
        its crossings and the true contact flag at each; all ascending and later than before."""
        self.events += event_rows.size
        events = [(r, 1, False) for r in event_rows.tolist()]  # plain ints, as are the crossings' rows
        for i, cross in enumerate(crossing_rows):
            self.crossings[i] += cross.size
            if cross.size == 0 and event_rows.size == 0:
                continue
            # merge in time order; at the same row the crossing goes first, so that it can close
            # an older waiting event and the new event then takes the earliest waiting crossing
            flags = np.asarray(crossing_in_contact[i], np.bool_).tolist()
            items = sorted([(r, 0, c) for r, c in zip(cross.tolist(), flags, strict=True)] + events)
            ev, cr, delays = self._waiting_events[i], self._waiting_crossings[i], self.delays[i]
            for row, is_event, in_contact in items:
                oldest = row - self.window
                while ev and ev[0] < oldest:
                    ev.pop(0)  # missed: no crossing within the window
                while cr and cr[0][0] < oldest:
                    self._false[i, int(cr.pop(0)[1])] += 1  # no event within the window
                if is_event:
                    if cr:
                        delays.append(cr.pop(0)[0] - row)
                    else:
                        ev.append(row)
                elif ev:
                    delays.append(row - ev.pop(0))
                else:
                    cr.append((row, in_contact))

    def result(self, dt: float) -> dict[str, F64]:
        """Per trial (trials,): events, recall, precision, delay_mean and delay_median (s), and
        the unmatched crossings at rows truly out of contact (false_out) and in contact (false_in).
        Items still waiting count as unmatched (the run ended within their window)."""
        matched = np.array([len(d) for d in self.delays], np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            recall = np.where(self.events > 0, matched / np.maximum(self.events, 1), np.nan)
            precision = np.where(self.crossings > 0, matched / np.maximum(self.crossings, 1), np.nan)
        false = self._false.astype(np.float64)
        for i, cr in enumerate(self._waiting_crossings):
            for _, in_contact in cr:
                false[i, int(in_contact)] += 1
        return {
            "events": self.events.astype(np.float64),
            "recall": recall,
            "precision": precision,
            "delay_mean": np.array([np.mean(d) * dt if d else np.nan for d in self.delays]),
            "delay_median": np.array([np.median(d) * dt if d else np.nan for d in self.delays]),
            "false_out": false[:, 0],
            "false_in": false[:, 1],
        }
