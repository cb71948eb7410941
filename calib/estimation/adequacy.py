"""Signature tests: does a solved fit's residual follow a known systematic error? (conventions §17)

The χ² test asks whether the residuals are as large as the error model says. An
error the model lacks but the fit half-absorbs can pass it: a per-leg lead error
leaves residuals that grow with each leg's extension, heat leaves residuals that
grow with machine time, and each may raise χ² only a little. A signature test
asks the sharper question: would adding that error's parameters to the model
explain significantly more of the residual than chance? It is the score
(Lagrange-multiplier) test of the extra parameters at the solved fit:

    Z⊥ = (I − P_J) Z,   Z⊥ = U S Vᵀ,   p = Uᵀ r,   T = pᵀ (I + Uᵀ D Dᵀ U)⁻¹ p

with r, J and Z the whitened residuals, Jacobian and extra columns (unit
variance under the equations' covariance), P_J the projection onto J's columns, and
D the whitened columns, at 1σ, of every systematic source the error model declares
but the equations leave out (each leg's lead, the heat as the statement draws it, the
joints' offsets): their declared size is no inadequacy, whether it is the test's own
source or another that leaves a residual along the same directions. Under the model
p ~ N(0, I + Uᵀ D Dᵀ U), so T ~ χ² with as many degrees of freedom as Z⊥ has directions
the fit cannot already take (a uniform lead error, an exact scale of the machine, is one
it can). With D the test's own columns alone, each parameter independent at σ_prior,
Uᵀ D = σ_prior S Vᵀ and T = Σ_j (u_jᵀ r)² / (1 + σ_prior² s_j²).

The χ² test itself is held to the same declaration (:class:`ResidualNull`): the lead,
the heat and the joints' offsets the error model declares are not in the equations'
covariance, and what of them the fit cannot take stays in its residual, χ² expected
larger than ν by their share.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import scipy.linalg
import scipy.special

from calib.estimation.accuracy import fitted_shift
from calib.setup.budget import ErrorBudget, thermal_factor

#: Singular values of Z⊥ below this fraction of Z's largest are directions the model already has (columns in the
#: Jacobian's span leave rounding error there: the test then has no direction, not one per column).
DIRECTION_TOLERANCE = 1e-6


def chi2_survival(statistic: float, dof: float) -> float:
    """P(χ²_dof ≥ ``statistic``): ``scipy.stats.chi2.sf(statistic, dof)``, the same float, without ``scipy.stats``.

    ``chi2.sf`` is ``scipy.special.chdtrc`` behind argument checks; importing ``scipy.stats`` for it alone costs
    most of a second at every start. Its edges are kept: NaN for ``dof`` ≤ 0, 1 for a ``statistic`` ≤ 0.
    """
    if not dof > 0:
        return math.nan
    if statistic <= 0:
        return 1.0
    return float(scipy.special.chdtrc(dof, statistic))


def off_jacobian(jacobian: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """``columns`` (m, e) projected off the span of ``jacobian`` (m, u): (I − P_J) Z, what a fit cannot take."""
    q, _ = scipy.linalg.qr(jacobian, mode="economic", check_finite=False)
    return columns - q @ (q.T @ columns)


@dataclasses.dataclass(frozen=True)
class ResidualNull:
    """How large χ² of a fit's whitened residuals is under its error model, the declared sources the equations'
    covariance leaves out included (conventions §17).

    Those sources (each leg's lead scale, thermal drift rate and joint offset, at their declared σ, the drift
    rates correlated as :func:`calib.setup.budget.thermal_factor` says) move the
    whitened residual by Z b, b ~ N(0, I); what of Z the fit cannot take, Z⊥ = (I − P_J) Z with singular
    values s_j, stays. The residual's covariance is then I on ν − k directions and 1 + s_j² on k: χ² is a sum
    of weighted χ²₁, taken as g·χ²_h with its mean and variance (Welch–Satterthwaite).

    Attributes
    ----------
    dof : int
        ν, the fit's degrees of freedom.
    declared : float
        Σ s_j²: what the declared sources add to χ²'s mean.
    declared_sq : float
        Σ s_j⁴.
    sources : tuple of str
        The sources held, as the report names them.
    """

    dof: int
    declared: float = 0.0
    declared_sq: float = 0.0
    sources: tuple[str, ...] = ()

    @property
    def mean(self) -> float:
        return self.dof + self.declared

    @property
    def sd(self) -> float:
        return math.sqrt(2.0 * (self.dof + 2.0 * self.declared + self.declared_sq))

    def survival(self, chi2: float) -> float:
        """P(χ² ≥ ``chi2``) under the model: :func:`chi2_survival` of χ²/g for h degrees of freedom."""
        if not self.dof > 0:
            return math.nan
        scale = self.sd**2 / (2.0 * self.mean)
        return chi2_survival(chi2 / scale, self.mean / scale)

    def expected(self) -> str:
        """What χ² is expected to be, as the verdict and the report say it (empty without declared sources)."""
        if not self.sources:
            return ""
        return f", {self.mean:.4g} ± {self.sd:.2g} expected with the declared {', '.join(self.sources)}"

    def to_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self) | {"sources": list(self.sources)}

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> ResidualNull:
        sources = tuple(str(name) for name in data.get("sources", ()))
        return cls(int(data["dof"]), float(data["declared"]), float(data["declared_sq"]), sources)


def residual_null(whitened_jacobian: np.ndarray, dof: int, sources: dict[str, np.ndarray]) -> ResidualNull:
    """:class:`ResidualNull` of a fit whose whitened Jacobian is ``whitened_jacobian`` (m, u), with ``sources``:
    each declared source's whitened columns (m, e) at 1σ of its parameters."""
    held = {name: columns for name, columns in sources.items() if columns.size and np.any(columns)}
    if not held:
        return ResidualNull(dof)
    columns = np.hstack(list(held.values()))
    squares = scipy.linalg.svdvals(off_jacobian(whitened_jacobian, columns), check_finite=False) ** 2
    return ResidualNull(dof, float(squares.sum()), float(np.sum(squares**2)), tuple(held))


@dataclasses.dataclass(frozen=True)
class SignatureTest:
    """One signature test of a fit.

    Attributes
    ----------
    name : str
        ``"lead"`` (residual against each leg's extension), ``"drift"`` (against machine time) or ``"joints"``
        (against each joint's pose-dependent error).
    statistic : float
        T, χ²-distributed with ``dof`` under the error model.
    dof : int
    p : float
        P(χ²_dof ≥ T): small means the residual carries the signature.
    estimates : (6,) tuple of float
        The extra parameters' least-squares values, per leg (``unit``), minimum-norm
        along the directions the model already has; for ``lead``, relative to
        their mean (a common lead error is a scale no plate can see).
    unit : str
    """

    name: str
    statistic: float
    dof: int
    p: float
    estimates: tuple[float, ...]
    unit: str

    def to_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self) | {"estimates": list(self.estimates)}

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> SignatureTest:
        statistic, dof, p = float(data["statistic"]), int(data["dof"]), float(data["p"])
        return cls(str(data["name"]), statistic, dof, p, tuple(float(v) for v in data["estimates"]), str(data["unit"]))


def score_test(
    jacobian: np.ndarray,
    residuals: np.ndarray,
    extra: np.ndarray,
    prior_sd: float = 0.0,
    declared: np.ndarray | None = None,
) -> tuple[float, int, float, np.ndarray]:
    """The score test of ``extra`` parameters at a least-squares solution (module docstring).

    Parameters
    ----------
    jacobian : (m, u) ndarray
        Whitened Jacobian of the solved fit.
    residuals : (m,) ndarray
        Whitened residuals at the solution.
    extra : (m, e) ndarray
        Whitened derivatives of the residuals with respect to the extra parameters.
    prior_sd : float
        The spread the error model declares for each extra parameter, independently (units of ``extra``'s
        parameters).
    declared : (m, k) ndarray, optional
        Whitened columns at 1σ of the declared sources the residual carries beyond the equations' covariance
        (the test's own among them, correlated as declared); counted besides ``prior_sd``: give one or the other.

    Returns
    -------
    statistic, dof, p, estimates : float, int, float, (e,) ndarray
    """
    orthogonal = off_jacobian(jacobian, extra)
    u, s, vt = scipy.linalg.svd(orthogonal, full_matrices=False, check_finite=False)
    scale = float(np.linalg.norm(extra, 2)) if extra.size else 0.0
    keep = s > DIRECTION_TOLERANCE * max(scale, np.finfo(float).tiny)
    if not keep.any():
        return 0.0, 0, 1.0, np.zeros(extra.shape[1])
    u, s, vt = u[:, keep], s[keep], vt[keep]
    projections = u.T @ residuals
    covariance = np.diag(1.0 + (prior_sd * s) ** 2)  # of the projections under the model
    if declared is not None and declared.size:
        spread = u.T @ np.reshape(declared, (len(residuals), -1))  # U ⊥ J: the fit takes none of them here
        covariance += spread @ spread.T
    statistic = float(projections @ scipy.linalg.cho_solve(scipy.linalg.cho_factor(covariance), projections))
    estimates = -vt.T @ (projections / s)  # the augmented fit's step: min ‖r + Z⊥β‖
    dof = int(keep.sum())
    return statistic, dof, chi2_survival(statistic, dof), estimates


def error_columns(
    offset_columns: np.ndarray, extensions: np.ndarray, time_s: np.ndarray | None, equations_per_row: int
) -> dict[str, np.ndarray]:
    """The residuals' derivatives (m, 6), unwhitened, with respect to each leg's lead scale and drift rate.

    Parameters
    ----------
    offset_columns : (m, 6) ndarray
        The residuals' derivatives with respect to the leg offsets q_off1..6 (a leg
        longer by δ at that row moves each residual by column·δ).
    extensions : (n, 6) ndarray, mm
        The encoder readings Δq of the n rows (m = n · equations_per_row).
    time_s : (n,) ndarray, s, or None
        Machine time of the rows (no ``drift`` without it, or when it does not change).

    Returns
    -------
    dict
        ``lead``: a leg longer than read by its scale × its extension (per unit scale);
        ``drift``: longer by its rate × the time from the rows' mean (per mm/h).
    """
    columns = {"lead": offset_columns * np.repeat(np.asarray(extensions, dtype=float), equations_per_row, axis=0)}
    if time_s is not None:
        hours = np.repeat(np.asarray(time_s, dtype=float) / 3600.0, equations_per_row)[:, None]
        if np.ptp(hours) > 0.0:
            columns["drift"] = offset_columns * (hours - hours.mean())
    return columns


@dataclasses.dataclass(frozen=True)
class Diagnosis:
    """What :func:`diagnose` finds of a solved fit, in its unknowns (u).

    Attributes
    ----------
    lead : (u, 6) ndarray
        ∂θ̂/∂s of each leg's lead scale (:func:`calib.estimation.accuracy.fitted_shift`).
    at_use : (u, e) ndarray or None
        ∂θ̂/∂ of each systematic source the statement holds at use (None without ``systematic``).
    heat : (u, 6) ndarray or None, mm per mm/h
        ∂θ̂/∂ of each leg's drift rate (None without machine time).
    tests : tuple of SignatureTest
    null : ResidualNull
        χ²'s distribution under the declared sources.
    declared : (u, k) ndarray
        How every declared source the residual's null holds (the lead, the heat, the joints), at 1σ, moves the
        unknowns: their covariance beside the noise's is ``declared @ declared.T``.
    """

    lead: np.ndarray
    at_use: np.ndarray | None
    heat: np.ndarray | None
    tests: tuple[SignatureTest, ...]
    null: ResidualNull
    declared: np.ndarray


def diagnose(
    whitened_jacobian: np.ndarray,
    whitened_residuals: np.ndarray,
    whiten: Callable[[np.ndarray], np.ndarray],
    offset_columns: np.ndarray,
    extensions: np.ndarray,
    time_s: np.ndarray | None,
    equations_per_row: int,
    budget: ErrorBudget,
    systematic: np.ndarray | None = None,
    *,
    dof: int,
    joint_offset: float = 0.0,
    lead_tested: bool = True,
) -> Diagnosis:
    """Every signature's score test at a solved fit, χ²'s distribution, and how the legs' lead, the joints and the
    heat during the measurement shifted its unknowns, the plate's fit and a set-up's alike.

    ``whitened_jacobian`` (m, u) and ``whitened_residuals`` (m,) at the solution; ``whiten`` makes
    unwhitened columns (arguments as :func:`error_columns`) rows of the whitened system (a set-up's:
    with zeros for its priors' rows); ``budget``: each signature's declared spread (lead, thermal drift).
    The extra parameters: ``lead``, a leg's length error proportional to its extension, a scale (ppm),
    in its five differences between legs (⊥ the common scale, which is no error a plate can see);
    ``drift``, proportional to machine time (µm/h); ``joints``, each universal joint's axis offset, the
    leg-length error that changes with pose (µm, prior ``joint_offset``).

    ``systematic`` (n, 6, e): each row's leg-length errors per unit of the sources the statement holds at
    use (:func:`calib.estimation.use.systematic_leg_errors`). ``lead_tested`` False: the fit's unknowns hold each
    leg's lead (a set-up's lead model), and no lead signature is tested — what of it the fit's own columns miss
    (they are taken at the motors' positions) is a sliver whose estimates mean nothing.

    Returns
    -------
    Diagnosis
        How the lead, the systematic sources and the heat shifted the unknowns, the tests, χ²'s distribution.
    """
    columns = error_columns(offset_columns, extensions, time_s, equations_per_row)
    if systematic is not None:
        rows = np.repeat(np.asarray(systematic, dtype=float), equations_per_row, axis=0)  # (m, 6, e)
        columns["joints"] = np.einsum("mi,mie->me", offset_columns, rows)
    white = {name: whiten(extra) for name, extra in columns.items() if name != "lead"}  # each whitened once
    differences = scipy.linalg.null_space(np.ones((1, 6)))  # (6, 5), orthonormal
    signatures = {"lead": (whiten(columns["lead"] @ differences), differences, "ppm", 1e6)} if lead_tested else {}
    if "drift" in white:
        signatures["drift"] = (white["drift"], np.eye(6), "µm/h", 1e3)
    if "joints" in white:
        signatures["joints"] = (white["joints"], np.eye(white["joints"].shape[1]), "µm", 1e3)
    declared, heat, at_use = {"lead": whiten(columns["lead"]) * budget.lead_sigma}, None, None
    if "drift" in white:  # correlated as the statement draws it
        declared["heat"] = white["drift"] @ thermal_factor() * budget.thermal_drift
        heat = fitted_shift(whitened_jacobian, white["drift"])
    if "joints" in white:
        at_use = fitted_shift(whitened_jacobian, white["joints"])
        declared["joints"] = white["joints"] * joint_offset
    held = np.hstack(list(declared.values()))  # every test allows for every declared source (module docstring)
    tests = []
    for name, (extra, basis, unit, factor) in signatures.items():  # per-leg values: basis @ parameters × factor
        statistic, directions, p, estimates = score_test(whitened_jacobian, whitened_residuals, extra, declared=held)
        tests.append(SignatureTest(name, statistic, directions, p, tuple((basis @ estimates * factor).tolist()), unit))
    null = residual_null(whitened_jacobian, dof, declared)
    lead = fitted_shift(whitened_jacobian, whiten(columns["lead"]))
    return Diagnosis(lead, at_use, heat, tuple(tests), null, fitted_shift(whitened_jacobian, held))
