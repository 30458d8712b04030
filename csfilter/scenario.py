"""Ground truth and sensor readings: simulated scenarios and recorded logs.

A scenario is a sequence of *rows* k = 0 … K on a common clock t_k = k·h. Row k holds the
position observation o_k, the F/T reading r_k (the force applied from k to k+1, as sensed) and,
where known, the truth: position x_k, velocity v_k, applied force u_k, the wall's force on the
palm λ_k and the contact flag. Filters start from row 0 and take one step per row.

Simulated scenarios are generated in blocks of rows (:class:`RowStream`), so a long run never
holds more than one block in memory; :func:`simulate` collects every row into a
:class:`Trajectory`. Recorded logs (:func:`load_log`) are Trajectories read from CSV.

Sensor noise is drawn from one ``numpy.random.Generator`` per trial and sensor, derived from
``(seed, trial)``: trial 7 of a batch is the same as trial 7 run on its own.

One job: the rows a run is filtered on, behind one interface (a RowStream of blocks), whether
they are simulated or read from a recorded log; a log's reader and its defaults (the wall prior a
log implies) are about 300 of its lines, the first part to move to a module of its own if it grows.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from . import dynamics
from ._types import F64
from .kernel_cache import kernel, warmup
from .params import ConfigError, Params, RunConfig, tiny_params
from .sensors import SensorLayer

if TYPE_CHECKING:
    from .worlds.simulate import MujocoScenario

__all__ = [
    "TRUTH_FIELDS",
    "LogFormatError",
    "RowStream",
    "Rows",
    "SimulatedScenario",
    "Trajectory",
    "TrajectoryScenario",
    "Truth",
    "load_log",
    "log_config",
    "log_text",
    "log_wall_defaults",
    "make_scenario",
    "simulate",
    "write_log",
]


@dataclass(frozen=True, kw_only=True)
class Truth:
    """The ground truth of some rows, each (rows,) or None where unknown (a recorded log).

    true_x, true_v : m, m/s; true_force : N, the applied force (the force the F/T sensor truly
    sees over the step from the row to the next); contact_force : N, the wall's λ over the step
    that ends at the row; true_contact : in contact (closed-form: λ > 0 or the gap within the
    contact tolerance; a MuJoCo world: λ above its contact force threshold); true_wall : m, where
    the wall's surface is at the row (a MuJoCo world; None where it is fixed at ``params.wall``).

    In a :class:`Rows` or :class:`Trajectory` these are trial 0's truth (what a face that shows
    one trial draws); where the trials differ (a MuJoCo world draws each trial's physics) its
    ``per_trial`` holds every trial's, each (trials, rows).
    """

    true_x: F64 | None = None
    true_v: F64 | None = None
    true_force: F64 | None = None
    contact_force: F64 | None = None
    true_contact: NDArray[np.bool_] | None = None
    true_wall: F64 | None = None


TRUTH_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Truth))


@dataclass(frozen=True)
class Rows(Truth):
    """A block of consecutive rows ``start … start+S−1``; sensor arrays are (trials, S).

    ``per_trial``: every trial's truth, each (trials, S), when the trials differ; None when they
    share it (then the truth fields, (S,), are every trial's). Score each trial against
    :meth:`trial_truth`, never against the (S,) fields alone.
    """

    start: int
    time: F64
    obs: F64
    reading: F64
    per_trial: Truth | None = None

    @property
    def count(self) -> int:
        return int(self.time.shape[0])

    def trial_truth(self) -> Truth:
        """The truth to score every trial with: (trials, S) arrays where the trials differ, else the
        shared (S,) ones (they broadcast against (trials, S) outputs alike)."""
        return self.per_trial if self.per_trial is not None else self


@dataclass(frozen=True)
class Trajectory(Truth):
    """A whole run: rows 0 … K. Sensor arrays are (trials, K+1); truth arrays are (K+1,) or None
    (trial 0's, and every trial's in ``per_trial``, each (trials, K+1), where the trials differ).

    ``true_contact`` alone may be known (a log with a contact column but no true position).
    """

    dt: float
    time: F64
    obs: F64
    reading: F64
    source: str = "simulated"
    per_trial: Truth | None = None

    @property
    def trials(self) -> int:
        return int(self.obs.shape[0])

    @property
    def steps(self) -> int:
        return int(self.time.shape[0]) - 1

    @property
    def onset_row(self) -> int | None:
        """First row in contact, or None (never, or unknown)."""
        if self.true_contact is None or not self.true_contact.any():
            return None
        return int(np.argmax(self.true_contact))

    def rows(self, start: int, stop: int) -> Rows:
        truth = {k: None if (a := getattr(self, k)) is None else a[start:stop] for k in TRUTH_FIELDS}
        per = None
        if self.per_trial is not None:
            pt = self.per_trial
            per = Truth(**{k: None if (a := getattr(pt, k)) is None else a[:, start:stop] for k in TRUTH_FIELDS})
        return Rows(start, self.time[start:stop], self.obs[:, start:stop], self.reading[:, start:stop], per, **truth)


class RowStream:
    """Sequential access to a scenario's rows: ``take(n)`` returns the next n rows."""

    def __init__(self, total_rows: int):
        self.next_row = 0
        self.total_rows = total_rows

    @property
    def remaining(self) -> int:
        return self.total_rows - self.next_row

    def take(self, count: int) -> Rows:
        count = min(count, self.remaining)
        if count <= 0:
            raise IndexError("the scenario has no rows left")
        rows = self._make(self.next_row, count)
        self.next_row += count
        return rows

    def _make(self, start: int, count: int) -> Rows:
        raise NotImplementedError


class TrajectoryScenario:
    """A recorded (or pre-simulated) trajectory served as a scenario."""

    def __init__(self, trajectory: Trajectory):
        self.trajectory = trajectory
        self.dt = trajectory.dt
        self.steps = trajectory.steps
        self.trials = trajectory.trials
        self.has_truth = trajectory.true_x is not None
        self.has_contact = trajectory.true_contact is not None
        self.varies_by_trial = trajectory.per_trial is not None

    def stream(self) -> RowStream:
        traj = self.trajectory

        class _S(RowStream):
            def _make(self, start: int, count: int) -> Rows:
                return traj.rows(start, start + count)

        return _S(traj.steps + 1)


# --------------------------------------------------------------------------- simulation
_rigid_force = kernel()(dynamics._rigid_force)
_compliant_force = kernel()(dynamics._compliant_force)
_integrate = kernel()(dynamics._integrate)
_in_contact = kernel()(dynamics._in_contact)


@kernel()
def _truth_rows(state, cfg, count, out):  # type: ignore[no-untyped-def]
    """Advance the truth ``count`` rows. state = [x, v, δ_prev, sensed, k, u_k];
    cfg = [h, m, wall, compliant, K, C, friction, profile, force, ramp, hold, eps, v_approach, gain]
    with profile 0 constant, 1 guarded (force ramp), 2 guarded approach (velocity servo);
    out (count, 5) = x, v, u (applied), λ, contact for each new row."""
    h, m, wall = cfg[0], cfg[1], cfg[2]
    for j in range(count):
        x, v, dp, sensed, k, u = state[0], state[1], state[2], state[3], state[4], state[5]
        ue = u
        if cfg[6] > 0.0:  # Coulomb friction, able to stop the palm within the step
            stop = m * v / h + u
            ue = u - min(max(stop, -cfg[6]), cfg[6])
        if cfg[3] > 0.5:
            lam, d = _compliant_force(x, dp, cfg[4], cfg[5], h, wall)
        else:
            lam = _rigid_force(x, v, ue, h, m, wall)
            d = 0.0
        xn, vn = _integrate(x, v, ue, lam, h, m)
        k += 1.0
        if lam > 0.0:
            sensed = 1.0
        t = k * h
        if cfg[7] > 1.5:  # guarded approach: velocity servo until contact is sensed, then hold
            if sensed > 0.5:
                un = cfg[10]
            else:
                un = min(max(cfg[13] * (cfg[12] - vn), -abs(cfg[8])), abs(cfg[8]))
        elif cfg[7] > 0.5:
            if sensed > 0.5:
                un = cfg[10]
            else:
                un = cfg[8] * (min(1.0, t / cfg[9]) if cfg[9] > 0.0 else 1.0)
        else:
            un = cfg[8]
        state[0], state[1], state[2], state[3], state[4], state[5] = xn, vn, d, sensed, k, un
        out[j, 0] = xn
        out[j, 1] = vn
        out[j, 2] = un
        out[j, 3] = lam
        out[j, 4] = 1.0 if _in_contact(xn, lam, wall, cfg[11]) else 0.0


def _initial_force(p: Params) -> float:
    if p.force_profile == "guarded":
        return 0.0 if p.ramp_time > 0 else p.force
    if p.force_profile == "guarded-approach":
        limit = abs(p.force)
        return min(max(p.velocity_gain * (p.approach_speed - p.v0), -limit), limit)
    return p.force


_PROFILE_CODE = {"constant": 0.0, "guarded": 1.0, "guarded-approach": 2.0}


class SimulatedScenario:
    """The block pushed toward the wall (docs/design.md section 3), for trials ``trial_ids``.

    The truth is deterministic, so it is the same for every trial; the sensors differ. The
    sensors are :class:`~csfilter.sensors.SensorLayer`'s: F/T reading r_k = u_k + bias + σ_ft·n
    (with ``ft_measures`` "contact", λ_{k+1} + bias + σ_ft·n: the wall's force over the step k → k+1)
    and observation o_k = x_k + σ_o·n, with the drift, quantisation, latency and dropout the
    parameters turn on.
    """

    has_truth = True
    has_contact = True
    varies_by_trial = False

    def __init__(self, params: Params, seed: int = 0, trial_ids: NDArray[np.int64] | list[int] | int = 1):
        self.params = params
        self.seed = seed
        ids = np.arange(trial_ids) if isinstance(trial_ids, int) else np.asarray(trial_ids, np.int64)
        self.trial_ids = ids
        self.trials = int(ids.size)
        self.dt = params.dt
        self.steps = params.steps
        p = params
        self._cfg = np.array(
            [
                p.dt,
                p.mass,
                p.wall,
                1.0 if p.truth_model == "compliant" else 0.0,
                p.truth_stiffness,
                p.truth_damping,
                p.friction,
                _PROFILE_CODE[p.force_profile],
                p.force,
                p.ramp_time,
                p.hold_force,
                p.contact_tolerance,
                p.approach_speed,
                p.velocity_gain,
            ]
        )

    def stream(self) -> RowStream:
        sc = self
        p = self.params
        sensors = SensorLayer(p, sc.seed, sc.trial_ids)
        u0 = _initial_force(p)
        # x, v, δ_prev (x_{-1} = x0 − h·v0), sensed, k, u_k
        state = np.array([p.x0, p.v0, max(0.0, p.x0 - p.dt * p.v0 - p.wall), 0.0, 0.0, u0])

        class _S(RowStream):
            def _make(self, start: int, count: int) -> Rows:
                truth = np.empty((count, 5))
                j0 = 0
                if start == 0:
                    truth[0] = [p.x0, p.v0, u0, 0.0, float(p.wall - p.x0 <= p.contact_tolerance)]
                    j0 = 1
                if count > j0:
                    _truth_rows(state, sc._cfg, count - j0, truth[j0:])
                sensed = truth[:, 2]  # the applied force u_k
                if p.ft_measures == "contact":  # λ over the step k → k+1: the next row's, one row ahead
                    ahead = np.empty((1, 5))
                    _truth_rows(state.copy(), sc._cfg, 1, ahead)  # deterministic: the next block's first row
                    sensed = np.concatenate([truth[1:, 3], ahead[:, 3]])
                obs, reading = sensors.measure(truth[:, 0], sensed)
                return Rows(
                    start,
                    (start + np.arange(count, dtype=np.float64)) * p.dt,
                    obs,
                    reading,
                    true_x=truth[:, 0].copy(),
                    true_v=truth[:, 1].copy(),
                    true_force=truth[:, 2].copy(),
                    contact_force=truth[:, 3].copy(),
                    true_contact=truth[:, 4] > 0.5,
                )

        return _S(self.steps + 1)


def make_scenario(
    params: Params, seed: int = 0, trial_ids: NDArray[np.int64] | list[int] | int = 1
) -> SimulatedScenario | MujocoScenario:
    """The simulated scenario ``params.world`` names, for trials ``trial_ids`` (a count or ids).

    ``closed-form``: :class:`SimulatedScenario`, the filters' own model; a MuJoCo world
    (``mujoco-arm``, ``mujoco-foot``, ``mujoco-table``): :class:`csfilter.worlds.simulate.MujocoScenario`,
    each trial with its own physics (``varies_by_trial``; rows carry every trial's truth in
    ``per_trial``). MuJoCo is imported only when a MuJoCo world is asked for.
    """
    if params.world == "closed-form":
        return SimulatedScenario(params, seed, trial_ids)
    from .worlds.simulate import MujocoScenario

    return MujocoScenario(params, seed, trial_ids)


def simulate(params: Params, trials: int = 1, seed: int = 0) -> Trajectory:
    """Every row of a simulated scenario (:func:`make_scenario`): sensor arrays (trials, steps+1),
    truth (steps+1,) (trial 0's; every trial's in ``per_trial`` where they differ)."""
    sc = make_scenario(params, seed, trials)
    rows = sc.stream().take(params.steps + 1)
    assert rows.true_x is not None
    truth = {k: getattr(rows, k) for k in TRUTH_FIELDS}
    return Trajectory(
        params.dt, rows.time, rows.obs, rows.reading, **truth, source="simulated", per_trial=rows.per_trial
    )


# --------------------------------------------------------------------------- CSV logs
class LogFormatError(ValueError):
    """A recorded log could not be read; the message names the line and column."""

    def __init__(self, message: str, line: int | None = None, column: str | None = None):
        self.line = line
        self.column = column
        where = ""
        if line is not None:
            where = f"line {line}" + (f", column '{column}'" if column else "") + ": "
        super().__init__(where + message)


LOG_COLUMNS = ("time", "position", "force", "contact", "input")


def _number(raw: str, column: str, line: int, allow_empty: bool) -> float:
    cell = raw.strip()
    if cell == "" and allow_empty:
        return math.nan
    try:
        value = float(cell)
    except ValueError:
        raise LogFormatError(f"{cell!r} is not a number", line, column) from None
    if not math.isfinite(value):
        raise LogFormatError(f"{cell!r} is not a finite number", line, column)
    return value


def _rows(reader: Any) -> Iterator[list[str]]:
    """The reader's rows, with the csv module's own errors (a field longer than its limit, a stray
    quote in strict mode) turned into :class:`LogFormatError` naming the line."""
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as e:
            msg = str(e)
            if "field larger than field limit" in msg:
                msg = (
                    f"a value is longer than {csv.field_size_limit()} characters; each cell holds one number "
                    "(is this a CSV log?)"
                )
            raise LogFormatError(msg, reader.line_num) from None
        yield row


_TRUE = {"1", "true", "yes", "y", "t"}
_FALSE = {"0", "false", "no", "n", "f"}


def load_log(source: str | Path | io.TextIOBase, *, max_rows: int = 1_000_001) -> Trajectory:
    """Read a recorded log from CSV into a one-trial :class:`Trajectory`.

    Columns (header required, any order, case-insensitive): ``time`` (s, strictly increasing and
    evenly spaced within 1 %), ``position`` (m, the observed position), ``force`` (N, the F/T
    reading), optional ``contact`` (0/1 or true/false), optional ``input`` (N, the known applied
    force over the step to the next row: gravity plus the commanded actuation; the input of a
    filter whose ``ft_model`` is "contact", 0 without the column). Empty ``position`` cells mean no
    observation at that row. ``source`` is a path or an open text stream.
    """
    text, name = _log_text_of(source)
    # newline="": the csv module splits the lines itself, so \n, \r\n and bare-\r endings (some
    # loggers write those) all read the same; a file read from a path arrives with \n already.
    reader = csv.reader(io.StringIO(text, newline=""))
    rows = _rows(reader)
    header = _log_header(reader, rows)
    times, pos, force, contact, known_input, lines = _log_data(reader, rows, header, max_rows)
    if len(times) < 2:
        raise LogFormatError("a log needs at least two data rows")
    t_arr = np.asarray(times)
    dt = _log_time_step(t_arr, lines)
    if not np.isfinite(pos[0]):
        raise LogFormatError("the first row needs a position (the filters start from it)", lines[0], "position")
    return Trajectory(
        dt,
        t_arr - t_arr[0],
        np.asarray(pos)[None, :],
        np.asarray(force)[None, :],
        true_contact=np.asarray(contact, bool) if contact else None,
        true_force=np.asarray(known_input) if known_input else None,  # the applied force, where the log knows it
        source=f"log: {name}",
    )


def _log_text_of(source: str | Path | io.TextIOBase) -> tuple[str, str]:
    """The text of a log and the name it is known by (its file's, or "upload" for a stream)."""
    if not isinstance(source, (str, Path)):
        return source.read(), "upload"
    path = Path(source)
    try:
        return path.read_text(encoding="utf-8-sig"), path.name
    except UnicodeDecodeError as e:
        raise LogFormatError(f"not UTF-8 text ({e.reason})") from None


def _blank(row: list[str]) -> bool:
    """An empty row, or a comment (its first cell starts with #)."""
    return not row or not any(c.strip() for c in row) or row[0].lstrip().startswith("#")


def _log_header(reader: Any, rows: Iterator[list[str]]) -> list[str]:
    """The log's header: its first row that is not blank, its columns checked (lower case)."""
    header: list[str] | None = None
    header_line = 0
    for row in rows:
        if not _blank(row):
            header = [c.strip().lower() for c in row]
            header_line = reader.line_num
            break
    if header is None:
        raise LogFormatError("the file is empty; expected a header line 'time,position,force[,contact]'")
    unknown = [c for c in header if c not in LOG_COLUMNS]
    missing = [c for c in ("time", "position", "force") if c not in header]
    if unknown or missing:
        raise LogFormatError(
            (f"unknown column(s) {unknown}; " if unknown else "")
            + (f"missing column(s) {missing}; " if missing else "")
            + "expected columns time, position, force and optionally contact, input",
            header_line,
        )
    return header


def _log_data(
    reader: Any, rows: Iterator[list[str]], header: list[str], max_rows: int
) -> tuple[list[float], list[float], list[float], list[bool], list[float], list[int]]:
    """The log's data rows after its header: times, positions (NaN: none), forces, contact flags
    and known inputs (each empty without its column) and each row's line number."""
    col = {c: header.index(c) for c in header}
    times: list[float] = []
    pos: list[float] = []
    force: list[float] = []
    known_input: list[float] = []
    contact: list[bool] = []
    lines: list[int] = []
    for row in rows:
        line = reader.line_num
        if _blank(row):
            continue
        if len(row) != len(header):
            raise LogFormatError(f"expected {len(header)} values, found {len(row)}", line)
        if len(times) >= max_rows:
            raise LogFormatError(f"too many rows; at most {max_rows} are accepted", line)

        def num(c: str, allow_empty: bool = False, row: list[str] = row, line: int = line) -> float:
            return _number(row[col[c]], c, line, allow_empty)

        t = num("time")
        if times and t <= times[-1]:
            raise LogFormatError(f"time {t:g} s does not increase (previous row: {times[-1]:g} s)", line, "time")
        times.append(t)
        lines.append(line)
        pos.append(num("position", allow_empty=True))
        force.append(num("force"))
        if "input" in col:
            known_input.append(num("input"))
        if "contact" in col:
            contact.append(_contact_flag(row[col["contact"]], line))
    return times, pos, force, contact, known_input, lines


def _contact_flag(raw: str, line: int) -> bool:
    cell = raw.strip().lower()
    if cell in _TRUE:
        return True
    if cell in _FALSE:
        return False
    raise LogFormatError(f"{cell!r} is not a contact flag; use 0/1 or true/false", line, "contact")


def _log_time_step(t_arr: NDArray[np.float64], lines: list[int]) -> float:
    """The log's time step: the median of its steps, every step within 1 % of it."""
    steps = np.diff(t_arr)
    dt = float(np.median(steps))
    bad = np.flatnonzero(np.abs(steps - dt) > 0.01 * dt)
    if bad.size:
        i = int(bad[0])
        raise LogFormatError(
            f"time step {steps[i]:g} s differs from the log's median step {dt:g} s by more than 1 %; "
            "resample the log to a fixed rate",
            lines[i + 1],
            "time",
        )
    return dt


def log_text(trajectory: Trajectory, trial: int = 0) -> str:
    """Trial ``trial`` of a trajectory as the CSV that :func:`load_log` reads: ``time,position,force``,
    ``contact`` where the truth knows it and ``input`` (the known applied force ū_k over the step
    to the next row, ``true_force``) where it knows that, one row per row (numbers as Python's repr,
    so they read back to the bit). What the filters of a run on the file see is exactly what they
    saw in the simulation: the delivered observations and F/T readings, the true contact flag, and
    the input a filter whose ``ft_model`` is "contact" takes."""
    if not 0 <= trial < trajectory.trials:
        raise ValueError(f"trial {trial} is not in this trajectory (it has trials 0 … {trajectory.trials - 1})")
    contact = _trial_field(trajectory, "true_contact", trial)
    known_input = _trial_field(trajectory, "true_force", trial)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    extra = [name for name, a in (("contact", contact), ("input", known_input)) if a is not None]
    w.writerow(["time", "position", "force", *extra])
    obs, reading = trajectory.obs[trial], trajectory.reading[trial]
    for k in range(trajectory.time.shape[0]):
        row = [repr(float(trajectory.time[k])), repr(float(obs[k])), repr(float(reading[k]))]
        if contact is not None:
            row.append("1" if contact[k] else "0")
        if known_input is not None:
            row.append(repr(float(known_input[k])))
        w.writerow(row)
    return buf.getvalue()


def _trial_field(trajectory: Trajectory, name: str, trial: int) -> NDArray[Any] | None:
    """One trial's row of a truth field (every trial's from ``per_trial`` where they differ)."""
    per = trajectory.per_trial
    if per is not None and getattr(per, name) is not None:
        return np.asarray(getattr(per, name)[trial])
    a = getattr(trajectory, name)
    return None if a is None else np.broadcast_to(a, trajectory.time.shape)


def write_log(trajectory: Trajectory, path: str | Path, trial: int = 0) -> None:
    """Write :func:`log_text` to ``path`` (to a temporary file renamed into place)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(log_text(trajectory, trial), encoding="utf-8")
    tmp.replace(path)


# A wall prior drawn from a log's own range is soft-uniform: flat over every position the log
# reached, widened by this fraction of the travel (at least LOG_PRIOR_MIN_MARGIN m) each way, with
# normal tails of that std beyond: no wall the log could explain is excluded.
LOG_PRIOR_MARGIN = 0.25
LOG_PRIOR_MIN_MARGIN = 0.005


def log_wall_prior(trajectory: Trajectory) -> dict[str, Any]:
    """The default wall prior for a recorded log (``params.wall_prior…``): soft-uniform, its core
    the log's whole travel [min, max] of the observed positions ± the margin (LOG_PRIOR_MARGIN of
    the travel, at least LOG_PRIOR_MIN_MARGIN m), its tails normal with the margin as their std.

    A palm stops at a rigid wall, and a foot's ground may lie at either end of its travel (which
    way is up is the log's choice); a compliant wall is passed a little, a settling ground sinks
    below where the foot first stood, and a push-off may reach further than the stance: the wall
    may be anywhere the log went, and the tails keep even a wall beyond it possible."""
    obs = trajectory.obs[0]
    top, bottom = float(np.nanmax(obs)), float(np.nanmin(obs))
    margin = max(LOG_PRIOR_MARGIN * (top - bottom), LOG_PRIOR_MIN_MARGIN)
    return {
        "wall_prior": "soft-uniform",
        "wall_prior_lo": round(bottom - margin, 9),
        "wall_prior_hi": round(top + margin, 9),
        "wall_prior_std": round(margin, 9),
    }


def describe_wall_prior(params: Any) -> str:
    """The wall prior of ``params`` in words, in mm (printed by the CLI, echoed in a result)."""
    mm = 1e3
    kind = params.wall_prior
    if kind == "normal":
        return f"normal, mean {mm * params.wall_prior_mean:g} mm, std {mm * params.wall_prior_std:g} mm"
    span = f"[{mm * params.wall_prior_lo:g}, {mm * params.wall_prior_hi:g}] mm"
    if kind == "uniform":
        return f"uniform over {span}"
    return f"soft-uniform: flat over {span}, normal tails of std {mm * params.wall_prior_std:g} mm beyond"


def log_wall_defaults(data: Mapping[str, Any], trajectory: Trajectory) -> tuple[dict[str, Any], str | None]:
    """The config for a recorded log when it does not say where the wall is.

    A user who brings a log rarely knows the wall to a millimetre. So unless the config gives
    the wall (``params.wall``) or says ``"wall": "known"``, the wall is estimated; and unless it
    gives a wall prior (any ``params.wall_prior…``), the prior is :func:`log_wall_prior`, which
    covers every position the log reached with a margin and soft tails. (The earlier default,
    the furthest position ± 25 % of the travel, excluded the ground of a hopping leg's log: its
    push-off went deeper than its stance.) Returns the new config and a sentence saying what was
    assumed (None if nothing). A config that is not an object is returned as it is, for
    validation to report.
    """
    if not isinstance(data, Mapping) or not isinstance(data.get("params", {}), Mapping):
        return data, None  # type: ignore[return-value]
    out = dict(data)
    params = dict(out.get("params", {}))
    if out.get("wall", "estimated" if "wall" not in params else "known") != "estimated":
        return out, None
    note = "wall estimated (no wall given)" if "wall" not in out else ""
    out["wall"] = "estimated"
    if not any(k.startswith("wall_prior") for k in params):
        prior = log_wall_prior(trajectory)
        params.update(prior)
        out["params"] = params
        lo, hi, sd = prior["wall_prior_lo"], prior["wall_prior_hi"], prior["wall_prior_std"]
        note = (note + "; " if note else "") + (
            f"wall prior soft-uniform: flat over [{lo:g}, {hi:g}] m (the log's whole travel ± "
            f"{100 * LOG_PRIOR_MARGIN:g} % of it), normal tails of std {sd:g} m beyond"
        )
    return out, note or None


def log_config(config: RunConfig, trajectory: Trajectory) -> RunConfig:
    """``config`` as the engine runs it on a recorded ``trajectory``: its trials, time step and length.

    The log dictates ``params.dt`` and ``params.steps`` (the echoed config says so), and a log is
    one recording, so ``trials`` must be 1. Raises :class:`ConfigError`, with the config's paths,
    when the config asks for more trials or its parameters do not accept the log's time step (an
    explicit compliant model that is stable at 2 ms may not be at the log's step).
    """
    if config.trials != trajectory.trials:
        raise ConfigError(
            [("trials", f"got {config.trials}; a log is one recording, so trials must be {trajectory.trials}")]
        )
    p = config.params
    if abs(trajectory.dt - p.dt) <= 1e-9 * p.dt and trajectory.steps == p.steps:
        return config
    try:
        return config.replace(params={"dt": trajectory.dt, "steps": trajectory.steps})
    except ConfigError as e:
        raise ConfigError(
            [
                (path, f"with the log's time step dt = {trajectory.dt:g} s and {trajectory.steps} steps: {msg}")
                for path, msg in e.errors
            ],
            e.omitted,
        ) from None


@warmup(__name__)
def _warm() -> None:
    simulate(tiny_params(), trials=2)
