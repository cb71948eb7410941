"""A Monte Carlo study's summary: per-cell statistics, the covariance check, the results tables and plots.

It reads what :mod:`testbed.lab.study` wrote into the study folder (its ``study.json`` and part files) and
writes ``summary.csv``, ``results.csv``, ``results.parquet``, ``distributions.png`` and
``predicted-vs-empirical.png`` beside them.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from calib.errors import HexcalError
from calib.files import write_bytes_atomic, write_text_atomic

from .study import SCREW_COLUMNS, STUDY_FILE, read_rows
from .study_factors import Study, factors, is_profile_key

SUMMARY_METRICS = (
    *("q_off_error_um", "max_param_error_um", "max_param_error_sigma"),
    *("validation_calibrated_pv_um", "validation_design_pv_um", "displacement_error_um", "displacement_predicted_um"),
    *("tool_error_um", "tool_error_x_um", "tool_error_y_um", "tool_error_z_um"),
    *("residual_rms_um", "residual_over_budget", "predicted_se_max_um", "wall_s"),
)


#: Converged runs a cell needs for the covariance check (an empirical spread).
MIN_RUNS_FOR_SPREAD = 3


def summarize(folder: str | os.PathLike[str]) -> tuple[list[dict[str, object]], Study]:
    """Per-cell statistics (median, 95th percentile, failure rate) and the covariance check.

    The covariance check compares, per parameter, the spread of (identified − true)
    over the cell's runs with the median predicted standard error: their ratio is 1
    when the covariance tells the truth.
    """
    folder = Path(folder)
    spec = folder / STUDY_FILE
    if not spec.is_file():
        raise HexcalError(f"{folder}: not a study folder (no {STUDY_FILE})")
    study = Study.from_dict(json.loads(spec.read_text(encoding="utf-8")))
    rows = read_rows(folder)
    if not rows:
        raise HexcalError(f"{folder}: no finished runs yet")
    varied = [name for name, values in study.factors.items() if len(values) > 1]
    cells = {cell: [row for row in rows if int(row["cell"]) == cell] for cell in sorted({int(r["cell"]) for r in rows})}
    table = []
    for cell, members in cells.items():
        ok = [r for r in members if r.get("converged")]
        entry: dict[str, object] = {
            "cell": cell,
            "label": ", ".join(f"{name}={members[0][name]}" for name in varied) or "all",
            **{name: value for name, value in members[0].items() if name in factors() or is_profile_key(name)},
            "runs": len(members),
            "failure_rate": 1.0 - len(ok) / len(members),
        }
        for metric in SUMMARY_METRICS:
            values = np.array([r[metric] for r in ok if r.get(metric) is not None], dtype=float)
            entry[f"{metric}_median"] = float(np.median(values)) if values.size else None
            entry[f"{metric}_p95"] = float(np.percentile(values, 95)) if values.size else None
        names = sorted({n for r in ok for n in r.get("parameter_errors_um") or {}})
        if len(ok) >= MIN_RUNS_FOR_SPREAD and names:
            errors = np.array([[(r["parameter_errors_um"] or {}).get(n, np.nan) for n in names] for r in ok])
            sigma = np.array([[(r["standard_errors_um"] or {}).get(n, np.nan) for n in names] for r in ok])
            spread = np.nanstd(errors, axis=0, ddof=1)
            predicted = np.nanmedian(sigma, axis=0)
            entry["spread_over_predicted_median"] = float(np.nanmedian(spread / predicted))
            entry["covariance_check"] = dict(zip(names, np.column_stack([predicted, spread]).tolist(), strict=True))
        table.append(entry)
    return table, study


def flat_row(row: dict[str, object]) -> dict[str, object]:
    """A run's row with one column per parameter: ``error_{name}_um`` (identified − true), ``sigma_{name}_um``; and
    one per leg of a per-leg column (the screws'): ``lead_error_ppm`` as ``lead_error_ppm_leg1`` … ``_leg6``."""
    flat = {key: value for key, value in row.items() if not isinstance(value, dict) and key not in SCREW_COLUMNS}
    for key in SCREW_COLUMNS:  # none where the fit did not estimate the screws
        flat.update({f"{key}_leg{leg}": item for leg, item in enumerate(row.get(key) or (), start=1)})
    flat.update({f"error_{name}_um": value for name, value in (row.get("parameter_errors_um") or {}).items()})
    flat.update({f"sigma_{name}_um": value for name, value in (row.get("standard_errors_um") or {}).items()})
    return flat


def _csv_text(rows: Sequence[dict[str, object]], columns: Sequence[str]) -> str:
    from calib.design.folder import csv_text
    from calib.files import csv_number

    return csv_text([columns, *([csv_number(row.get(column, "")) for column in columns] for row in rows)])


def _write_parquet(path: Path, rows: Sequence[dict[str, object]], columns: Sequence[str]) -> None:
    """``results.parquet``: the results' columns typed (pyarrow comes with the testbed's extra)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({column: [row.get(column) for row in rows] for column in columns})
    buffer = pa.BufferOutputStream()
    pq.write_table(table, buffer)
    write_bytes_atomic(path, buffer.getvalue().to_pybytes())


def write_summary(folder: str | os.PathLike[str]) -> list[dict[str, object]]:
    """``summary.csv``, ``results.csv``, ``results.parquet`` and the plots, into the study folder; returns the table."""
    from matplotlib.ticker import NullFormatter

    from calib.plots import _pyplot

    folder = Path(folder)
    table, study = summarize(folder)
    rows = read_rows(folder)
    flat = [flat_row(row) for row in sorted(rows, key=lambda r: (r["cell"], r["run"]))]
    columns = list(dict.fromkeys(key for row in flat for key in row))  # every run's columns, first seen first
    write_text_atomic(folder / "results.csv", _csv_text(flat, columns))
    _write_parquet(folder / "results.parquet", flat, columns)
    write_text_atomic(folder / "summary.csv", _csv_text(table, [k for k in table[0] if k != "covariance_check"]))

    plt = _pyplot()
    labels = [entry["label"] for entry in table]
    by_cell = {entry["cell"]: [r for r in rows if r["cell"] == entry["cell"] and r.get("converged")] for entry in table}
    figure, axes = plt.subplots(1, 3, figsize=(15, max(3.5, 0.35 * len(table) + 1.5)))
    for ax, metric, title in zip(
        axes,
        ("max_param_error_um", "validation_calibrated_pv_um", "displacement_error_um"),
        ("largest parameter error (µm)", "validation P-V, calibrated (µm)", "displacement error, calibrated (µm)"),
        strict=True,
    ):
        data = [[r[metric] for r in by_cell[e["cell"]] if r.get(metric) is not None] or [np.nan] for e in table]
        ax.boxplot(data, orientation="horizontal", tick_labels=labels if ax is axes[0] else [""] * len(labels))
        ax.set(xscale="log", title=title)
        ax.xaxis.set_minor_formatter(NullFormatter())  # decade labels only: minor labels overlap
        ax.grid(True, axis="x", alpha=0.3)
    figure.suptitle(f"{study.runs} runs per cell")
    figure.tight_layout()
    figure.savefig(folder / "distributions.png", dpi=110)
    plt.close(figure)

    figure, ax = plt.subplots(figsize=(5.5, 5))
    checked = [entry for entry in table if entry.get("covariance_check")]
    for entry in checked:
        predicted, spread = np.array(list(entry["covariance_check"].values())).T
        ax.loglog(predicted, spread, ".", label=entry["label"], alpha=0.7)
    if checked:
        limits = ax.get_xlim()
        ax.plot(limits, limits, "k--", linewidth=1, label="spread = predicted")
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_minor_formatter(NullFormatter())
    else:
        most = max(len(by_cell[e["cell"]]) for e in table)
        message = f"no cell has the {MIN_RUNS_FOR_SPREAD} converged runs\na spread needs (most: {most})"
        ax.text(0.5, 0.5, message, ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("predicted standard error (µm, median over runs)")
    ax.set_ylabel("empirical spread of the error (µm)")
    ax.set_title("Does the covariance tell the truth?")
    if checked:
        ax.legend(fontsize=6)
    ax.grid(True, which="both", alpha=0.3)
    figure.tight_layout()
    figure.savefig(folder / "predicted-vs-empirical.png", dpi=110)
    plt.close(figure)
    return table
