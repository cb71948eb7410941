"""The report's figures: each a PNG drawn from what a run folder holds (:mod:`calib.run.contents`).

A plate run's (convergence, parameter errors, validation line, predicted accuracy
map and volume, ballbar traces), either's residuals, and a set-up run's accuracy bars; each
sets its margins when made (:func:`calib.plots.fixed_margins`), so a figure is drawn
once. The report (:mod:`calib.run.report`) says where each one is shown.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from calib.acquisition.setup_measurements import setup_groups
from calib.checks.ballbar import PLANES, BallbarTrace, evaluate_trace
from calib.checks.validation import ValidationResult
from calib.estimation.accuracy import per_axis_sigma
from calib.estimation.result import IdentificationResult
from calib.machine.kinematics import forward_kinematics, point_positions
from calib.plots import TITLE_Y, _pyplot, fixed_margins
from calib.run.contents import RunContents


def _save(figure, path) -> None:
    # Each figure sets its margins when made (fixed_margins): no tight_layout, one draw per figure.
    figure.savefig(path, dpi=110)
    _pyplot().close(figure)


def plot_convergence(ident: IdentificationResult, path) -> None:
    figure, (left, right) = _pyplot().subplots(1, 2, figsize=(10, 3.8))
    fixed_margins(figure, left=0.85, right=0.15, bottom=0.6, top=0.4, wspace=0.25)
    left.semilogy(np.arange(1, len(ident.cost_history) + 1), ident.cost_history, marker="o")
    left.set(xlabel="iteration", ylabel="cost ½Σ(g/σ)²")
    left.set_title("Convergence (paper Fig. 6 / 9a)", y=TITLE_Y)
    left.grid(True, alpha=0.3)
    if len(ident.value_history):
        iterations = np.arange(1, len(ident.value_history) + 1)
        for i in range(1, 7):
            k = ident.parameters.index(f"q_off{i}")
            right.plot(iterations, (ident.value_history[:, k] - ident.values[k]) * 1e3, label=f"q_off{i}")
        right.set_yscale("symlog", linthresh=1.0)
        right.set(xlabel="iteration", ylabel="q_off − final (µm)")
        right.set_title("Leg offsets per iteration (Fig. 7 / 9b)", y=TITLE_Y)
        right.legend(fontsize=7, ncol=2)
        right.grid(True, alpha=0.3)
    _save(figure, path)


def plot_parameter_errors(names, errors, sigma, path) -> None:
    figure, axes = _pyplot().subplots(figsize=(11, 3.8))
    fixed_margins(figure, left=0.85, right=0.15, bottom=0.7, top=0.4)
    x = np.arange(len(names))
    axes.bar(x, errors * 1e3, color="#4a7ab5", label="identified − true")
    zero = np.zeros_like(x, dtype=float)
    axes.errorbar(x, zero, yerr=3 * sigma * 1e3, fmt="none", ecolor="#c0392b", capsize=2, label="±3 predicted σ")
    axes.set_xticks(x, names, rotation=90, fontsize=7)
    axes.set_ylabel("µm")
    axes.set_title("Parameter errors in the identification's gauge", y=TITLE_Y)
    axes.legend(fontsize=8)
    axes.grid(True, axis="y", alpha=0.3)
    _save(figure, path)


def plot_validation(validation: dict[str, ValidationResult], path) -> None:
    figure, axes = _pyplot().subplots(1, len(validation), figsize=(5 * len(validation), 3.5), squeeze=False)
    fixed_margins(figure, left=0.9, right=0.15, bottom=0.6, top=0.7, wspace=0.25)
    for ax, (label, line) in zip(axes[0], validation.items(), strict=True):
        ax.plot(line.positions, line.heights * 1e3, marker=".")
        ax.set_title(f"{label} model: P-V {line.peak_to_valley * 1e3:.1f} µm", y=TITLE_Y)
        ax.set(xlabel="position along Y_W (mm)", ylabel="height error (µm)")
        ax.grid(True, alpha=0.3)
    figure.suptitle("Validation line (paper Fig. 10)")
    _save(figure, path)


def plot_accuracy_map(ident: IdentificationResult, path, volume: np.ndarray | None = None) -> None:
    """Per axis, the predicted 1σ of the tool point over the working volume's level mid-plane, relative to home.

    ``volume``: the working volume's poses for the calibrated model, when already at hand.
    """
    model = ident.geometry
    home = np.asarray(model.home_pose, dtype=float)
    volume = ident.workspace.poses(model) if volume is None else volume
    level = volume[np.all(np.isclose(volume[:, :3], home[:3]), axis=1) & np.isclose(volume[:, 5], home[5])]
    low, high = level[:, 3:5].min(axis=0), level[:, 3:5].max(axis=0)
    X, Y = np.meshgrid(np.linspace(low[0], high[0], 21), np.linspace(low[1], high[1], 21), indexing="ij")
    grid = np.tile(home, (X.size, 1))
    grid[:, 3], grid[:, 4] = X.ravel(), Y.ravel()
    sigma = per_axis_sigma(model, ident.covariance, ident.parameters, np.vstack([home, grid]))[1:] * 1e3
    figure, axes = _pyplot().subplots(1, 3, figsize=(13, 4.2), sharey=True)
    fixed_margins(figure, left=0.85, right=0.4, bottom=0.5, top=0.55, wspace=0.08)
    for axis, ax in enumerate(axes):
        image = ax.pcolormesh(X - home[3], Y - home[4], sigma[:, axis].reshape(X.shape), shading="auto", cmap="viridis")
        figure.colorbar(image, ax=ax, label=f"predicted 1σ of the tool point's {'XYZ'[axis]} (µm)")
        ax.set(aspect="equal", xlabel="tool point X_W − home (mm)")
        ax.set_title(f"{'XYZ'[axis]} error", y=TITLE_Y)
    axes[0].set_ylabel("tool point Y_W − home (mm)")
    figure.suptitle("Predicted accuracy over the working volume (level platform at home height), relative to home")
    _save(figure, path)


def plot_residuals(run: RunContents, path) -> None:
    """Normalised residuals against each leg's extension, machine time and the table: where a model error shows."""
    ident, model = run.identification, run.design.machine
    data = run.measurements  # a set-up's file reads as a plate's, its plane column the (touch, level) group
    normalised = ident.normalised
    figure, axes = _pyplot().subplots(3, 3, figsize=(12, 9))
    fixed_margins(figure, left=0.8, right=0.25, bottom=0.6, top=0.5, wspace=0.3, hspace=0.4)

    def against(ax, values: np.ndarray | None, label: str) -> None:  # each row's residuals against its value
        if values is not None:
            ax.plot(np.repeat(values, normalised.shape[1]), normalised.ravel(), ".", markersize=3)
            ax.set_xlabel(label)
        ax.set_ylabel("residual / σ")
        ax.grid(True, alpha=0.3)

    for leg, ax in enumerate(axes.flat[:6]):
        against(ax, data.dq[:, leg], f"leg {leg + 1} extension (mm)")
    against(axes.flat[6], None if data.time is None else data.time / 3600.0, "machine time (h)")
    if data.time is None:
        axes.flat[6].text(0.5, 0.5, "no time_s column", ha="center", transform=axes.flat[6].transAxes)
    ax = axes.flat[7]
    if run.setup is not None:  # a set-up's rows by their (touch, level) group: a reference's own error shows
        groups = setup_groups(run.setup)
        names = [f"{run.setup.touches[t].reference}\n{run.setup.touches[t].levels[lv]:g}" for t, lv in groups]
        against(ax, data.plane, "reference and level, mm (the plane column's group)")
        ax.set_xticks(range(len(groups)), names, fontsize=7)
    else:
        poses = forward_kinematics(model, data.dq).poses
        contacts = point_positions(poses, ident.operator.sensing_points(model)).reshape(-1, 3)
        limit = max(3.0, float(np.abs(normalised).max()))
        x, y = contacts[:, 0], contacts[:, 1]
        image = ax.scatter(x, y, c=normalised.ravel(), cmap="coolwarm", vmin=-limit, vmax=limit)
        figure.colorbar(image, ax=ax, label="residual / σ")
        ax.set(aspect="equal", xlabel="X_W (mm)", ylabel="Y_W (mm)")
    ax = axes.flat[8]
    ax.hist(normalised.ravel(), bins=30)
    ax.set_xlabel("residual / σ")
    ax.set_title(f"χ² = {ident.chi2:.4g}, ν = {ident.dof}", y=TITLE_Y)
    where = "the set-up's groups" if run.setup is not None else "the table"
    figure.suptitle(f"Residuals: against each leg, machine time and {where} (structure means a model error)")
    _save(figure, path)


def plot_accuracy_volume(run: RunContents, path) -> None:
    """Per axis, the predicted 95 % band of the tool point over the working volume, and the truth where known."""
    ident, poses = run.identification, run.volume_poses
    band = 2.0 * per_axis_sigma(ident.geometry, ident.covariance, ident.parameters, poses) * 1e3
    true = run.true_volume
    figure, axes = _pyplot().subplots(3, 1, figsize=(11, 7.5), sharex=True)
    fixed_margins(figure, left=0.8, right=0.15, bottom=0.6, top=0.5, hspace=0.12)
    index = np.arange(len(poses))
    for axis, ax in enumerate(axes):
        label = "predicted ±2σ (the fit's covariance; the declared lead not included)"
        ax.fill_between(index, -band[:, axis], band[:, axis], color="#9ecae1", step="mid", label=label)
        if true is not None and len(true["errors_mm"]) == len(poses):
            ax.plot(index, true["errors_mm"][:, axis] * 1e3, "o", color="#c0392b", markersize=3, label="true")
        ax.set_ylabel(f"{'XYZ'[axis]} error (µm)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("pose of the working volume (home first; level, then tilted about X and Y)")
    figure.suptitle("Tool-point accuracy over the working volume, relative to home")
    _save(figure, path)


def plot_ballbar(
    traces: dict[str, BallbarTrace], path, title: str = "Ballbar (ISO 230-4)", results: dict | None = None
) -> None:
    """Polar error traces per plane, as a ballbar program draws them: the deviation about the LSQ circle.

    ``results``: each trace's :func:`calib.checks.ballbar.evaluate_trace`, by the same keys, when already at hand.
    """
    results = {key: evaluate_trace(trace) for key, trace in traces.items()} if results is None else results
    planes = sorted({key.split("-")[0] for key in traces}, key=list(PLANES).index)
    plt = _pyplot()
    figure, axes = plt.subplots(1, len(planes), figsize=(4.6 * len(planes), 4.8), subplot_kw={"projection": "polar"})
    # The polar axes' angle labels lie outside them: room for those, the titles and the suptitle.
    fixed_margins(figure, left=0.55, right=0.45, bottom=0.35, top=0.8, wspace=0.25)
    for ax, plane in zip(np.atleast_1d(axes), planes, strict=True):
        spans = []
        for key, trace in traces.items():
            if not key.startswith(plane) or (result := results[key]) is None:
                continue
            basis = np.column_stack([np.cos(trace.angles), np.sin(trace.angles)])
            centred = (trace.deviations - basis @ (np.array(result.centre_offset_um) * 1e-3)) * 1e3
            spans.append((key, trace, centred - centred.mean(), result))
        scale = max([float(np.abs(c).max()) for _, _, c, _ in spans] + [1.0])
        ring = 2.0 * scale  # the nominal circle, drawn at twice the largest deviation
        ax.plot(np.linspace(0, 2 * np.pi, 361), np.full(361, ring), color="0.6", linewidth=0.8)
        for key, trace, centred, result in spans:
            label = f"{key.split('-')[1]}: G {result.circular_deviation_um:.2f} µm"
            ax.plot(trace.angles, ring + centred, linewidth=1.0, label=label)
        ax.set_rlim(0.0, ring + 1.2 * scale)
        ax.set_yticklabels([])
        # Above the 90° label, which lies outside the polar axes (a fixed place: no measuring draw).
        ax.set_title(f"{plane.upper()}  (ring = nominal; ±{scale:.2f} µm to the edge)", fontsize=9, y=TITLE_Y, pad=26)
        if spans:
            ax.legend(fontsize=7, loc="lower right")
        else:
            ax.text(0.5, 0.5, "over range", transform=ax.transAxes, ha="center")
    figure.suptitle(title)
    _save(figure, path)


#: The statistics of a set-up's accuracy statement, in the report's order (its table, and this figure's
#: bars in µm): summary key, label, unit.
SETUP_STATISTICS = (
    ("max_um", "largest 3-D tool-point error", "µm"),
    ("x_um", "largest X error", "µm"),
    ("y_um", "largest Y error", "µm"),
    ("z_um", "largest Z error", "µm"),
    ("orientation_urad", "largest platform turn", "µrad"),
)


def plot_setup_accuracy(accuracy: dict, path: str | os.PathLike[str]) -> Path:
    """Per-axis bars of a set-up run's statement (95th percentiles), beside the truth when it is known."""
    keys = [key for key, _, unit in SETUP_STATISTICS if unit == "µm"]
    figure, axes = _pyplot().subplots(figsize=(6.4, 3.6))
    fixed_margins(figure, left=0.7, right=0.15, bottom=0.4, top=0.15)
    position = np.arange(len(keys))
    predicted = accuracy.get("predicted") or {}
    axes.bar(position - 0.2, [predicted.get(k, np.nan) for k in keys], 0.4, label="predicted (95 %)")
    if accuracy.get("true"):
        axes.bar(position + 0.2, [accuracy["true"].get(k, np.nan) for k in keys], 0.4, label="true (virtual)")
    axes.axhline(accuracy["tolerance_um"], color="grey", linestyle=":", linewidth=1, label="tolerance")
    axes.set_xticks(position, ["3-D", "X", "Y", "Z"])
    axes.set_ylabel("largest error over the working volume, µm")
    axes.legend()
    _save(figure, path)
    return Path(path)
