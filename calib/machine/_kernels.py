"""Compiled kernels for the leg-loop equations (numba).

The front ends in :mod:`calib.machine.kinematics`, :mod:`calib.machine.legs` and
:mod:`calib.estimation.equations` validate and normalise input, then call these. Every kernel works on flat
batches: poses (n, 6) with rotations first (rad) and positions (mm),
R = Rz·Ry·Rx. Nothing raises inside a kernel: failures are status codes or NaN.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

CONVERGED = 0
MAX_ITERATIONS = 1
SINGULAR = 2
DIVERGED = 3
OUTSIDE_STROKE = 4
OTHER_ASSEMBLY = 5


def arg(array, dtype=np.float64) -> np.ndarray:
    """An argument for a kernel: C-contiguous, aligned and writable, of ``dtype``.

    numba compiles (and caches) one machine-code version per argument type,
    and read-only arrays are another type: every call site passes its arrays
    through here, so each kernel has exactly one version, compiled once per
    installation and then loaded from the cache (``__pycache__`` beside this file).
    """
    # np.require takes ~2 µs an array, half of a one-configuration call: the usual cases go around it
    if type(array) is np.ndarray and array.dtype == dtype:
        flags = array.flags
        if flags.c_contiguous and flags.aligned:
            return array if flags.writeable else array.copy()
    return np.require(array, dtype=dtype, requirements=("C", "A", "W"))


# Parameter kinds of the loop-closure derivative (see calib.estimation.equations._parameter_layout)
KIND_OFFSET, KIND_BASE, KIND_PLATFORM, KIND_ORIGIN, KIND_PROBE = 0, 1, 2, 3, 4

# Angles enter the Jacobian multiplied by a lever arm of a few hundred mm; scaling
# the angle columns by this length makes the pivot ratio a unit-free singularity test.
_ANGLE_SCALE_MM = 300.0


@nb.njit(cache=True, error_model="numpy", inline="always")
def rotation_terms(wx, wy, wz):  # pragma: no cover - compiled
    """R = Rz·Ry·Rx (row-major, 9 entries), then a_x (3) and the x, y of a_y = Rz·e_y.

    ∂(R v)/∂Ω_k = a_k × (R v) with a_x = Rz·Ry·e_x, a_y = Rz·e_y, a_z = e_z.
    """
    cx, sx = math.cos(wx), math.sin(wx)
    cy, sy = math.cos(wy), math.sin(wy)
    cz, sz = math.cos(wz), math.sin(wz)
    row_x = (cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx)
    row_y = (sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx)
    row_z = (-sy, cy * sx, cy * cx)
    return row_x + row_y + row_z + (cz * cy, sz * cy, -sy, -sz, cz)


@nb.njit(cache=True, error_model="numpy")
def leg(rotation, position, joint, base):  # pragma: no cover - compiled
    """One leg at a pose: its row of ∂q/∂x, then its length (a 7-tuple).

    ``rotation``: :func:`rotation_terms` of the pose's angles; ``position`` its (P_x, P_y, P_z); ``joint`` the
    leg's platform joint in {P}, ``base`` its base joint in {W}. The row: [(R P_i × u_i) · a_k for k = x, y, z,
    u_i], u_i the leg's unit vector. Scalars only, so that a call passes no array (no reference counting).
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22, axx, axy, axz, ayx, ayy = rotation
    px, py, pz = joint
    wx = r00 * px + r01 * py + r02 * pz
    wy = r10 * px + r11 * py + r12 * pz
    wz = r20 * px + r21 * py + r22 * pz
    lx = position[0] + wx - base[0]
    ly = position[1] + wy - base[1]
    lz = position[2] + wz - base[2]
    length = math.sqrt(lx * lx + ly * ly + lz * lz)
    ux, uy, uz = lx / length, ly / length, lz / length
    # u · (a × w) = a · (w × u)
    cxp = wy * uz - wz * uy
    cyp = wz * ux - wx * uz
    czp = wx * uy - wy * ux
    return axx * cxp + axy * cyp + axz * czp, ayx * cxp + ayy * cyp, czp, ux, uy, uz, length


# leg_at, newton_row, step_scale and newton_one are inlined where they are called: a call counts references on
# each of its array arguments (atomic operations), per iteration and per configuration.
@nb.njit(cache=True, error_model="numpy", inline="always")
def leg_at(rotation, x, platform, base_world, i):  # pragma: no cover - compiled
    """:func:`leg` i at pose x, its scalars taken from the arrays of poses and joints."""
    position, joint = (x[3], x[4], x[5]), (platform[i, 0], platform[i, 1], platform[i, 2])
    return leg(rotation, position, joint, (base_world[i, 0], base_world[i, 1], base_world[i, 2]))


@nb.njit(cache=True, error_model="numpy")
def legs_and_jacobian(x, platform, base_world, lengths, jacobian):  # pragma: no cover - compiled
    """Leg lengths (6,) and ∂q/∂x (6, 6) at pose x (rows: :func:`leg`); writes into the output arrays."""
    rotation = rotation_terms(x[0], x[1], x[2])
    for i in range(6):
        row = leg_at(rotation, x, platform, base_world, i)
        for k in range(6):
            jacobian[i, k] = row[k]
        lengths[i] = row[6]


@nb.njit(cache=True, error_model="numpy", inline="always")
def newton_row(rotation, x, platform, base_world, target, i):  # pragma: no cover - compiled
    """Row i of the Newton step's system, as :func:`solve6_rows` takes it: ∂q_i/∂x, angle columns scaled by
    _ANGLE_SCALE_MM as :func:`solve6` scales them, then the residual target_i − q_i (mm)."""
    row = leg_at(rotation, x, platform, base_world, i)
    s = _ANGLE_SCALE_MM
    return (row[0] * s, row[1] * s, row[2] * s, row[3], row[4], row[5], target[i] - row[6])


@nb.njit(cache=True, error_model="numpy")
def solve6(matrix, rhs, out, work):  # pragma: no cover - compiled
    """Solve matrix · out = rhs for a 6 × 6 leg Jacobian and m right-hand sides (6, m).

    Gaussian elimination with partial pivoting, written out rather than calling
    LAPACK so that a singular configuration is a flag (the returned pivot
    ratio), not an exception inside a parallel loop, and nothing is allocated
    per solve. Angle columns are scaled by _ANGLE_SCALE_MM so the pivot ratio
    is unit-free. ``work`` is a (6, 6 + m) scratch array.
    """
    m = rhs.shape[1]
    width = 6 + m
    for i in range(6):
        for j in range(3):
            work[i, j] = matrix[i, j] * _ANGLE_SCALE_MM
        for j in range(3, 6):
            work[i, j] = matrix[i, j]
        for j in range(m):
            work[i, 6 + j] = rhs[i, j]
    largest, smallest = 0.0, np.inf
    for k in range(6):
        pivot_row = k
        best = abs(work[k, k])
        for i in range(k + 1, 6):
            value = abs(work[i, k])
            if value > best:
                best, pivot_row = value, i
        if pivot_row != k:
            for j in range(k, width):
                work[k, j], work[pivot_row, j] = work[pivot_row, j], work[k, j]
        largest, smallest = max(largest, best), min(smallest, best)
        if best == 0.0:
            return 0.0
        inverse_pivot = 1.0 / work[k, k]
        for i in range(k + 1, 6):
            factor = work[i, k] * inverse_pivot
            if factor != 0.0:
                for j in range(k + 1, width):
                    work[i, j] -= factor * work[k, j]
    for r in range(m):
        for i in range(5, -1, -1):
            value = work[i, 6 + r]
            for j in range(i + 1, 6):
                value -= work[i, j] * out[j, r]
            out[i, r] = value / work[i, i]
        for j in range(3):
            out[j, r] *= _ANGLE_SCALE_MM
    return smallest / largest


@nb.njit(cache=True, error_model="numpy")
def _eliminated(row, pivot_row, factor):  # pragma: no cover - compiled
    """row − factor · pivot_row, all 7 entries (those left of the pivot column are never read again)."""
    if factor == 0.0:
        return row
    head = (row[0] - factor * pivot_row[0], row[1] - factor * pivot_row[1], row[2] - factor * pivot_row[2])
    tail = (row[3] - factor * pivot_row[3], row[4] - factor * pivot_row[4], row[5] - factor * pivot_row[5])
    return head + tail + (row[6] - factor * pivot_row[6],)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _pivot_column(k, state):  # pragma: no cover - compiled
    """Column k of :func:`solve6_rows`'s elimination: the first of rows k … 5 with the largest |entry k| swapped
    into row k, its multiples taken from the rows below. ``state``: (singular, largest and smallest pivot so
    far, the 6 rows); a zero pivot makes it singular, and a singular state passes unchanged.

    Inlined with k a constant, so every test of k folds away: what is left is the written-out elimination.
    """
    singular, largest, smallest, rows = state
    if singular:
        return state
    pivot, best, top = k, abs(rows[k][k]), rows[k]
    pivot, best, top = _larger(1, k, pivot, best, top, rows)
    pivot, best, top = _larger(2, k, pivot, best, top, rows)
    pivot, best, top = _larger(3, k, pivot, best, top, rows)
    pivot, best, top = _larger(4, k, pivot, best, top, rows)
    pivot, best, top = _larger(5, k, pivot, best, top, rows)
    largest, smallest = max(largest, best), min(smallest, best)
    if best == 0.0:
        return True, largest, smallest, rows
    inverse_pivot = 1.0 / top[k]
    rows = (
        _swapped_row(0, k, pivot, rows, top, inverse_pivot),
        _swapped_row(1, k, pivot, rows, top, inverse_pivot),
        _swapped_row(2, k, pivot, rows, top, inverse_pivot),
        _swapped_row(3, k, pivot, rows, top, inverse_pivot),
        _swapped_row(4, k, pivot, rows, top, inverse_pivot),
        _swapped_row(5, k, pivot, rows, top, inverse_pivot),
    )
    return False, largest, smallest, rows


@nb.njit(cache=True, error_model="numpy", inline="always")
def _larger(i, k, pivot, best, top, rows):  # pragma: no cover - compiled
    """The pivot search's step at row i of column k: row i if below k and larger (the first of equals stays)."""
    if i > k and abs(rows[i][k]) > best:
        return i, abs(rows[i][k]), rows[i]
    return pivot, best, top


@nb.njit(cache=True, error_model="numpy", inline="always")
def _swapped_row(i, k, pivot, rows, top, inverse_pivot):  # pragma: no cover - compiled
    """Row i after column k's step: the pivot row ``top`` at k, the row it left at ``pivot``, rows below k
    eliminated."""
    if i < k:
        return rows[i]
    if i == k:
        return top
    row = rows[k] if i == pivot else rows[i]
    return _eliminated(row, top, row[k] * inverse_pivot)


@nb.njit(cache=True, error_model="numpy")
def solve6_rows(r0, r1, r2, r3, r4, r5):  # pragma: no cover - compiled
    """:func:`solve6` for one right-hand side, the Newton step: rows r_i = (matrix row i with the angle columns
    already scaled, right-hand side i) -> (pivot ratio, solution 6-tuple); a singular matrix gives (0.0, zeros).

    The same operations in the same order as :func:`solve6`, so every result is bit for bit the same; but
    on tuples, each column's step inlined, so that the 42 entries stay in registers instead of a scratch array
    and no array crosses a call (the solve was over half of the forward kinematics' time).
    """
    s = _ANGLE_SCALE_MM
    state = (False, 0.0, np.inf, (r0, r1, r2, r3, r4, r5))
    state = _pivot_column(0, state)
    state = _pivot_column(1, state)
    state = _pivot_column(2, state)
    state = _pivot_column(3, state)
    state = _pivot_column(4, state)
    state = _pivot_column(5, state)
    singular, largest, smallest, (r0, r1, r2, r3, r4, r5) = state
    if singular:
        return 0.0, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    x5 = r5[6] / r5[5]
    x4 = (r4[6] - r4[5] * x5) / r4[4]
    x3 = (r3[6] - r3[4] * x4 - r3[5] * x5) / r3[3]
    x2 = (r2[6] - r2[3] * x3 - r2[4] * x4 - r2[5] * x5) / r2[2]
    x1 = (r1[6] - r1[2] * x2 - r1[3] * x3 - r1[4] * x4 - r1[5] * x5) / r1[1]
    x0 = (r0[6] - r0[1] * x1 - r0[2] * x2 - r0[3] * x3 - r0[4] * x4 - r0[5] * x5) / r0[0]
    return smallest / largest, (x0 * s, x1 * s, x2 * s, x3, x4, x5)


@nb.njit(cache=True, error_model="numpy", inline="always")
def step_scale(step, max_step_rad, max_step_mm):  # pragma: no cover - compiled
    """Factor ≤ 1 that keeps every angle step ≤ max_step_rad and shift ≤ max_step_mm."""
    scale = 1.0
    for k in range(3):
        if abs(step[k, 0]) * scale > max_step_rad:
            scale = max_step_rad / abs(step[k, 0])
        if abs(step[k + 3, 0]) * scale > max_step_mm:
            scale = max_step_mm / abs(step[k + 3, 0])
    return scale


@nb.njit(cache=True, error_model="numpy", inline="always")
def newton_one(base_world, platform, target, guess, limits, leg_signs, x, step):  # pragma: no cover - compiled
    """Newton–Raphson on one configuration; x (6,) receives the pose.

    ``limits`` are the settings as :func:`forward_batch` takes them: (tolerance, max_iterations,
    max_step_rad, max_step_mm, singular_ratio). ``leg_signs`` (6,) are the signs of the legs'
    vertical components on the machine's assembly mode; a solution with other signs is
    OTHER_ASSEMBLY. ``step`` is a (6, 1) scratch array.
    Returns (status, iterations, largest leg residual in mm).
    """
    tolerance, max_iterations, max_step_rad, max_step_mm, singular_ratio = limits
    for k in range(6):
        x[k] = guess[k]
    count = 0
    while True:
        rotation = rotation_terms(x[0], x[1], x[2])
        r0 = newton_row(rotation, x, platform, base_world, target, 0)
        r1 = newton_row(rotation, x, platform, base_world, target, 1)
        r2 = newton_row(rotation, x, platform, base_world, target, 2)
        r3 = newton_row(rotation, x, platform, base_world, target, 3)
        r4 = newton_row(rotation, x, platform, base_world, target, 4)
        r5 = newton_row(rotation, x, platform, base_world, target, 5)
        largest = 0.0
        for residual in (r0[6], r1[6], r2[6], r3[6], r4[6], r5[6]):
            largest = max(largest, abs(residual))
        if not math.isfinite(largest):
            return DIVERGED, count, largest
        if largest < tolerance:
            # entry 5 of a row is the z component of the leg's unit vector
            for i, uz in enumerate((r0[5], r1[5], r2[5], r3[5], r4[5], r5[5])):
                if uz * leg_signs[i] <= 0.0:
                    return OTHER_ASSEMBLY, count, largest
            return CONVERGED, count, largest
        if count >= max_iterations:
            return MAX_ITERATIONS, count, largest
        ratio, solution = solve6_rows(r0, r1, r2, r3, r4, r5)
        if not ratio > singular_ratio:
            return SINGULAR, count, largest
        step[0, 0], step[1, 0], step[2, 0], step[3, 0], step[4, 0], step[5, 0] = solution
        scale = step_scale(step, max_step_rad, max_step_mm)
        for k in range(6):
            x[k] += scale * step[k, 0]
        count += 1


#: Below this many configurations forward_batch runs on the calling thread: waking the thread pool costs more
#: (milliseconds on a loaded machine, where the call waits for every thread to be scheduled).
SERIAL_BELOW = 64


@nb.njit(cache=True, error_model="numpy")
def _forward_range(first, last, *arguments):  # pragma: no cover - compiled
    """:func:`forward_batch` for configurations first … last − 1, on one thread, with one set of scratch arrays.

    ``arguments``: (base_world, platform, offsets, dq, guesses, home, home_inverse, stroke, then the
    ``limits`` of :func:`newton_one`, leg_signs, poses, iterations, residuals, status).
    """
    base_world, platform, offsets, dq, guesses, home, home_inverse, stroke = arguments[:8]
    limits, leg_signs = arguments[8:13], arguments[13]
    poses, iterations, residuals, status = arguments[14:]
    max_step_rad, max_step_mm = limits[2], limits[3]
    x = np.empty(6)
    start = np.empty(6)
    target = np.empty(6)
    step = np.empty((6, 1))
    for c in range(first, last):
        inside = True
        for i in range(6):
            target[i] = offsets[i] + dq[c, i]
            if dq[c, i] < stroke[0] or dq[c, i] > stroke[1]:
                inside = False
        if not inside:
            poses[c] = np.nan
            iterations[c] = 0
            residuals[c] = np.nan
            status[c] = OUTSIDE_STROKE
            continue
        if guesses.shape[0] == 0:
            for k in range(6):
                value = 0.0
                for i in range(6):
                    value += home_inverse[k, i] * dq[c, i]
                step[k, 0] = value
            scale = step_scale(step, max_step_rad, max_step_mm)
            for k in range(6):
                start[k] = home[k] + scale * step[k, 0]
        else:
            for k in range(6):
                start[k] = guesses[c, k]
        state, count, largest = newton_one(base_world, platform, target, start, limits, leg_signs, x, step)
        for k in range(6):
            poses[c, k] = x[k] if state == CONVERGED else np.nan
        iterations[c] = count
        residuals[c] = largest
        status[c] = state


@nb.njit(cache=True, parallel=True, error_model="numpy")
def forward_batch(n_chunks, *arguments):  # pragma: no cover - compiled
    """Newton–Raphson forward kinematics for a batch of encoder readings dq (n, 6).

    ``arguments`` are :func:`_forward_range`'s: (base_world, platform, offsets, dq, guesses, home,
    home_inverse, stroke, tolerance, max_iterations, max_step_rad, max_step_mm, singular_ratio, leg_signs,
    poses, iterations, residuals, status). ``guesses`` (n, 6) are the starting poses, or an empty
    (0, 6) array to start from the home pose plus the linearised step ``home_inverse · dq`` (Newton's first
    step from home, the same Jacobian for every configuration), limited like every other step. Readings
    outside ``stroke`` (lower, upper) are flagged OUTSIDE_STROKE and not solved. The configurations are cut
    into ``n_chunks`` chunks shared among the threads (fewer than SERIAL_BELOW: one, on this thread).
    """
    n = arguments[3].shape[0]
    if n < SERIAL_BELOW or n_chunks < 2:
        _forward_range(0, n, *arguments)
        return
    for chunk in nb.prange(n_chunks):
        _forward_range(chunk * n // n_chunks, (chunk + 1) * n // n_chunks, *arguments)


@nb.njit(cache=True, parallel=True, error_model="numpy")
def jacobians_batch(base_world, platform, poses, lengths, jacobians):  # pragma: no cover
    """Leg lengths (n, 6) and ∂q/∂x (n, 6, 6) for a batch of poses."""
    for c in nb.prange(poses.shape[0]):
        legs_and_jacobian(poses[c], platform, base_world, lengths[c], jacobians[c])


@nb.njit(cache=True, parallel=True, error_model="numpy")
def pose_parameter_jacobian_batch(
    base_world, platform, poses, legs, kinds, components, out
):  # pragma: no cover - compiled
    """∂x/∂ρ (n, 6, p) by implicit differentiation: −(∂Φ/∂x)⁻¹ ∂Φ/∂ρ.

    Column j of ∂Φ/∂ρ is sparse: parameter j of kind ``kinds[j]`` acts on leg
    ``legs[j]`` (all legs for the base origin) along axis ``components[j]``:
    q_off,i: −e_i; B_i: −u_i,a e_i; P_i: (u_i · R e_a) e_i; ᵂB_1: −u_·,a;
    probe ball: 0. A singular leg Jacobian gives NaN.
    """
    p = legs.shape[0]
    for c in nb.prange(poses.shape[0]):
        lengths = np.empty(6)
        jacobian = np.empty((6, 6))
        identity = np.eye(6)
        inverse = np.empty((6, 6))
        work = np.empty((6, 12))
        legs_and_jacobian(poses[c], platform, base_world, lengths, jacobian)
        if not solve6(jacobian, identity, inverse, work) > 0.0:
            out[c, :, :] = np.nan
            continue
        r = rotation_terms(poses[c, 0], poses[c, 1], poses[c, 2])
        for j in range(p):
            kind, leg, axis = kinds[j], legs[j], components[j]
            for row in range(6):
                value = 0.0
                if kind == KIND_OFFSET:
                    value = inverse[row, leg]
                elif kind == KIND_BASE:
                    value = inverse[row, leg] * jacobian[leg, 3 + axis]
                elif kind == KIND_PLATFORM:
                    along = jacobian[leg, 3] * r[axis] + jacobian[leg, 4] * r[3 + axis] + jacobian[leg, 5] * r[6 + axis]
                    value = -inverse[row, leg] * along
                elif kind == KIND_ORIGIN:
                    for i in range(6):
                        value += inverse[row, i] * jacobian[i, 3 + axis]
                out[c, row, j] = value


@nb.njit(cache=True, parallel=True, error_model="numpy")
def point_jacobian_batch(poses, pose_jacobian, points, out):  # pragma: no cover - compiled
    """∂(ᵂ point)/∂ρ (n, 3, p) of points fixed in {P} (one (3,) per configuration: points (n, 3)).

    d(p + R v) = dp + Σ_k (a_k × R v) dΩ_k.
    """
    p = pose_jacobian.shape[2]
    for c in nb.prange(poses.shape[0]):
        r00, r01, r02, r10, r11, r12, r20, r21, r22, axx, axy, axz, ayx, ayy = rotation_terms(
            poses[c, 0], poses[c, 1], poses[c, 2]
        )
        point = points[c]
        vx = r00 * point[0] + r01 * point[1] + r02 * point[2]
        vy = r10 * point[0] + r11 * point[1] + r12 * point[2]
        vz = r20 * point[0] + r21 * point[1] + r22 * point[2]
        # a_k × v for a_x = (axx, axy, axz), a_y = (ayx, ayy, 0), a_z = (0, 0, 1)
        tx = (axy * vz - axz * vy, ayy * vz, -vy)
        ty = (axz * vx - axx * vz, -ayx * vz, vx)
        tz = (axx * vy - axy * vx, ayx * vy - ayy * vx, 0.0)
        for j in range(p):
            d0, d1, d2 = pose_jacobian[c, 0, j], pose_jacobian[c, 1, j], pose_jacobian[c, 2, j]
            out[c, 0, j] = pose_jacobian[c, 3, j] + tx[0] * d0 + tx[1] * d1 + tx[2] * d2
            out[c, 1, j] = pose_jacobian[c, 4, j] + ty[0] * d0 + ty[1] * d1 + ty[2] * d2
            out[c, 2, j] = pose_jacobian[c, 5, j] + tz[0] * d0 + tz[1] * d1 + tz[2] * d2


@nb.njit(cache=True, error_model="numpy")
def follow_path(
    base_world, platform, offsets, dq, start, limits, leg_signs, max_halvings, poses, iterations, residuals, status
):  # pragma: no cover - compiled
    """Forward kinematics along a path of encoder readings dq (n, 6), each from the last.

    Continuation: configuration c starts from the pose found for c − 1, the
    first from ``start`` (where the machine is; the readings there are those
    that close its loops; ``limits`` as :func:`newton_one` takes them). Where Newton fails from
    there, the step is split into 2, 4, … 2**max_halvings equal steps in
    encoder space, so the solution stays on the branch the machine moves
    along. After a configuration that cannot be reached the rest of the path
    is NaN with that configuration's status. Serial: a path is one machine.
    """
    n = dq.shape[0]
    x = np.empty(6)
    trial = np.empty(6)
    target = np.empty(6)
    lengths = np.empty(6)
    jacobian = np.empty((6, 6))
    step = np.empty((6, 1))
    previous = start.copy()
    # the readings at the start: whatever closes the loops at ``start``
    legs_and_jacobian(previous, platform, base_world, lengths, jacobian)
    previous_dq = lengths - offsets
    for c in range(n):
        state, count, largest = MAX_ITERATIONS, 0, np.inf
        pieces = 1
        for _ in range(max_halvings + 1):
            trial[:] = previous
            total = 0
            for piece in range(1, pieces + 1):
                fraction = piece / pieces
                for i in range(6):
                    target[i] = offsets[i] + previous_dq[i] + fraction * (dq[c, i] - previous_dq[i])
                state, count, largest = newton_one(base_world, platform, target, trial, limits, leg_signs, x, step)
                total += count
                if state != CONVERGED:
                    break
                trial[:] = x
            if state == CONVERGED:
                break
            pieces *= 2
        iterations[c] = total
        residuals[c] = largest
        status[c] = state
        if state != CONVERGED:  # the rest of the path is not reached
            poses[c:] = np.nan
            iterations[c + 1 :] = 0
            residuals[c + 1 :] = np.nan
            status[c + 1 :] = state
            break
        previous[:] = trial
        poses[c] = trial
        previous_dq[:] = dq[c]
