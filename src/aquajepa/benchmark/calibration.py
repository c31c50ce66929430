"""The benchmark's pre-registered calibration criteria and their verdicts (issue 13).

The one place of the criteria of docs/benchmark-calibration.md, written before any calibration
result was seen: what the three non-learned diagnostic controllers (``blind``, ``reactive``,
``oracle``; :mod:`aquajepa.benchmark.diagnostics`) must do on the factorial scenarios for the
closed-loop benchmark to tell world models apart. ``benchmarks/benchmark_calibration.py`` and
the report's "Benchmark calibration" section both judge with :func:`evaluate_criteria` and
tabulate with :func:`summarize`.

Pure Python on per-episode records (mappings, or a DataFrame's rows) with the closed-loop
record's fields (docs/interfaces.md): ``method`` (the controller), ``regime`` (``nominal`` /
``shifted``), ``success`` and, where used, ``layout``, ``jerlov``, ``final_error``,
``collision`` (obstacle contact) and ``seabed_contact``. No torch, no simulator.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

DIAGNOSTIC_CONTROLLERS = ("blind", "reactive", "oracle")  # the calibration study, in table order

# Pre-registered thresholds (docs/benchmark-calibration.md, "Pre-registered criteria").
BLIND_MAX = 0.35  # blind success over all its episodes, at most
REACTIVE_MAX = 0.60  # reactive success over all its episodes, at most
REACTIVE_SHIFT_RATIO = 0.6  # reactive shifted success at most this times its nominal success
ORACLE_NOMINAL_MIN = 0.95  # oracle nominal success, at least
ORACLE_SHIFTED_MIN = 0.70  # oracle shifted success, at least
PASS, FAIL, NOT_RUN = "PASS", "FAIL", "not run"


@dataclass(frozen=True)
class Criterion:
    """One criterion's outcome: ``id`` (e.g. ``C-blind``), ``rule`` (what must hold), ``measured``
    (the measured value as text), ``value`` (the measured fraction, None when not run) and
    ``verdict`` (``PASS``, ``FAIL`` or ``not run``: a controller or regime without episodes)."""

    id: str
    rule: str
    measured: str
    value: float | None
    verdict: str


def _rows(records: Iterable[Mapping[str, Any]] | Any) -> list[Mapping[str, Any]]:
    """Records as a list of mappings (a pandas DataFrame gives its rows)."""
    if hasattr(records, "to_dict"):
        return list(records.to_dict("records"))
    return list(records)


def _success(rows: list[Mapping[str, Any]], method: str, regime: str | None = None) -> tuple[int, int]:
    """(successes, episodes) of ``method`` (in ``regime``, default all)."""
    chosen = [r for r in rows if r["method"] == method and (regime is None or r["regime"] == regime)]
    return sum(bool(r["success"]) for r in chosen), len(chosen)


def _fraction(count: tuple[int, int]) -> float | None:
    return count[0] / count[1] if count[1] else None


def _text(count: tuple[int, int]) -> str:
    return f"{count[0] / count[1]:.1%} ({count[0]}/{count[1]})" if count[1] else "-"


def _verdict(ok: bool | None) -> str:
    return NOT_RUN if ok is None else (PASS if ok else FAIL)


def evaluate_criteria(records: Iterable[Mapping[str, Any]] | Any) -> list[Criterion]:
    """Each pre-registered criterion's measured value and verdict, in the order of the docs:
    C-blind, C-react-all, C-react-shift, C-oracle-nom, C-oracle-shift, C-collision.

    ``records``: per-episode records (module docstring) of any controllers; rows of other
    controllers are ignored. The criteria are defined on the 120 factorial scenarios; on fewer
    episodes the verdict is that of the episodes given (the caller says how many).
    C-collision checks the rule "an obstacle contact ends the episode as a failure": no episode
    of a diagnostic controller is a success with ``collision`` set (``not run`` without them).
    """
    rows = _rows(records)
    checks = []
    for cid, method, threshold in (("C-blind", "blind", BLIND_MAX), ("C-react-all", "reactive", REACTIVE_MAX)):
        count = _success(rows, method)
        value = _fraction(count)
        checks.append(Criterion(cid, f"{method} success <= {threshold:.0%}", _text(count), value,
                                _verdict(None if value is None else value <= threshold)))
    nominal, shifted = _success(rows, "reactive", "nominal"), _success(rows, "reactive", "shifted")
    nominal_rate, shifted_rate = _fraction(nominal), _fraction(shifted)
    ok = None if nominal_rate is None or shifted_rate is None else shifted_rate <= REACTIVE_SHIFT_RATIO * nominal_rate
    checks.append(Criterion(
        "C-react-shift", f"reactive shifted success <= {REACTIVE_SHIFT_RATIO} x its nominal success",
        f"{_text(shifted)} vs {REACTIVE_SHIFT_RATIO} x {_text(nominal)}" if ok is not None else "-",
        None if ok is None else shifted_rate, _verdict(ok)))
    for cid, regime, threshold in (("C-oracle-nom", "nominal", ORACLE_NOMINAL_MIN),
                                   ("C-oracle-shift", "shifted", ORACLE_SHIFTED_MIN)):
        count = _success(rows, "oracle", regime)
        value = _fraction(count)
        checks.append(Criterion(cid, f"oracle {regime} success >= {threshold:.0%}", _text(count), value,
                                _verdict(None if value is None else value >= threshold)))
    diagnostic = [r for r in rows if r["method"] in DIAGNOSTIC_CONTROLLERS]
    collided = [r for r in diagnostic if bool(r["collision"])]
    wrong = sum(bool(r["success"]) for r in collided)
    rates = ", ".join(f"{m} {_rate(diagnostic, m, 'collision'):.0%}" for m in DIAGNOSTIC_CONTROLLERS
                      if any(r["method"] == m for r in diagnostic))
    checks.append(Criterion(
        "C-collision", "an obstacle contact ends the episode as a failure (collision rates reported)",
        f"{wrong} of {len(collided)} collided episodes counted as a success; obstacle collision {rates}"
        if diagnostic else "-", len(collided) / len(diagnostic) if diagnostic else None,
        _verdict(None if not diagnostic else wrong == 0)))
    return checks


def _rate(rows: list[Mapping[str, Any]], method: str, key: str) -> float:
    chosen = [bool(r[key]) for r in rows if r["method"] == method]
    return sum(chosen) / len(chosen) if chosen else math.nan


def summarize(records: Iterable[Mapping[str, Any]] | Any) -> dict[str, dict[str, Any]]:
    """Per controller (diagnostic ones first, in table order, then any other): for each group
    (``all``, ``regime=<r>``, ``layout=<l>``, ``jerlov=<j>``, levels sorted) ``successes``,
    ``episodes``, ``success`` (fraction), mean ``final_error`` (m) and the ``collision`` and
    ``seabed`` rates (NaN where the records lack the field); ``cpu_s_per_episode`` where rows
    carry ``cpu_s``."""
    rows = _rows(records)
    methods = [m for m in DIAGNOSTIC_CONTROLLERS if any(r["method"] == m for r in rows)]
    methods += sorted({r["method"] for r in rows} - set(methods))
    out: dict[str, dict[str, Any]] = {}
    for method in methods:
        items = [r for r in rows if r["method"] == method]
        groups = {"all": items}
        for factor in ("regime", "layout", "jerlov"):
            for level in sorted({r[factor] for r in items if factor in r}):
                groups[f"{factor}={level}"] = [r for r in items if r.get(factor) == level]
        out[method] = {key: _group(group) for key, group in groups.items()}
        if all("cpu_s" in r for r in items):
            out[method]["cpu_s_per_episode"] = sum(float(r["cpu_s"]) for r in items) / len(items)
    return out


def _group(rows: list[Mapping[str, Any]]) -> dict[str, Any]:
    def mean(key: str, cast=float) -> float:
        if not rows or any(key not in r for r in rows):
            return math.nan
        return sum(cast(r[key]) for r in rows) / len(rows)

    successes = sum(bool(r["success"]) for r in rows)
    return {"successes": successes, "episodes": len(rows), "success": successes / len(rows) if rows else math.nan,
            "final_error": mean("final_error"), "collision": mean("collision", bool),
            "seabed": mean("seabed_contact", bool)}
