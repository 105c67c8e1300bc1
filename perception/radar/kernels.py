"""Compiled (numba) cell arithmetic of the detection-fidelity model.

The dense model's cost is a few thousand scatterer-cell entries per frame; as numpy array passes it
was ~100 small calls (sorts, unique, bincount, integral images), ~2 ms a frame. These loops do the same
floating-point operations in the same order (sums in scatterer order, ties to the first entry, the same
integral image), so the model's output is unchanged bit for bit (tests/perception/test_radar_speed_equivalence.py
keeps the numpy version as the reference). arctan2, the complex modulus and log10 stay in numpy, whose
SIMD versions round differently from libm's; the kernels' cos, sin, exp and hypot give numpy's values here
(the equivalence tests would show a machine where they do not).

The range-Doppler scratch map (four float64 per cell, interleaved: one cache line per cell) and its
touched flags are allocated once per thread and map size (`detection._scratch_maps`); the flags are
passed in zeroed and left zeroed.
"""

from __future__ import annotations

import numpy as np

from perception.jit import (
    F8,
    F8_1D,
    F8_1D_C,
    F8_2D_C,
    GENERATOR,
    I1_1D,
    I4_1D,
    I8,
    I8_1D,
    I8_2D,
    U1_1D_C,
    kernel,
)


@kernel(I8_1D, U1_1D_C)
def _ascending(cells, touched):
    """The distinct cells of `cells`, each flagged in the uint8 map `touched` (its length a multiple of 8), in
    ascending order: a scan of the flags over their span, eight at a time (a car's cells lie in a few dozen
    range rows), or a sort when the span is long."""
    n = len(cells)
    if n == 0:
        return cells.copy()
    lo, hi = cells.min(), cells.max()
    if hi - lo > 64 * n:
        return np.sort(cells)
    words = touched.view(np.uint64)
    out = np.empty(n, np.int64)
    k = 0
    for w in range(lo // 8, hi // 8 + 1):
        if words[w] != 0:
            for c in range(8 * w, 8 * w + 8):
                if touched[c]:
                    out[k] = c
                    k += 1
    return out


@kernel(F8, F8)
def _wrap(v: float, vmax: float) -> float:
    """numpy's (v + vmax) % (2 vmax) - vmax, without fmod where one period up or down is enough (the
    same roundings: the period subtracted from a value in [period, 2 period) is exact)."""
    a, p = v + vmax, 2 * vmax
    if 0.0 <= a < p:
        m = a
    elif p <= a < 2 * p:
        m = a - p
    elif -p <= a < 0.0:
        m = a + p
    else:
        m = a % p
    return m - vmax


@kernel(F8_2D_C, U1_1D_C, I8, F8, F8, F8, I8)
def _add(scratch, touched, c, zr, zi, a, j):
    """Add entry j (field zr + j zi, amplitude a) to cell c's coherent sum, keeping the strongest entry (ties to
    the first); True when it is the cell's first entry."""
    if touched[c] == 0:
        touched[c] = 1
        scratch[c, 0] = 0.0 + zr  # as a sum from 0, bit for bit
        scratch[c, 1] = 0.0 + zi
        scratch[c, 2] = a
        scratch[c, 3] = j
        return True
    scratch[c, 0] += zr
    scratch[c, 1] += zi
    if a > scratch[c, 2]:
        scratch[c, 2] = a
        scratch[c, 3] = j
    return False


@kernel(I8_1D, F8_2D_C, U1_1D_C)
def _collect(order, scratch, touched):
    """(cells ascending, field real, field imag, strongest entry) of the cells in `order`; clears their flags."""
    cells = _ascending(order, touched)
    n = len(cells)
    f_re = np.empty(n)
    f_im = np.empty(n)
    best = np.empty(n, np.int64)
    for k in range(n):
        c = cells[k]
        f_re[k], f_im[k], best[k] = scratch[c, 0], scratch[c, 1], int(scratch[c, 3])
        touched[c] = 0
    return cells, f_re, f_im, best


@kernel(F8_1D, F8_1D, F8_1D, F8_1D, F8_1D, F8_1D, F8_1D, I8, I8, F8, F8, F8, F8_2D_C, U1_1D_C)
def sweep_cells(r, v, v0, v1, amp, e_re, e_im, n_r, n_d, dr, dv, vmax, scratch, touched):
    """Coherent sum per range-Doppler cell of the scatterers, each spread over the Doppler cells its
    rotation sweeps during the CPI (v0 -> v1, over cells of width dv; amplitude / sqrt(n) in each of n).

    r, v: range and (aliased) radial velocity at mid-CPI; v0, v1: radial velocity at a quarter and three
    quarters of the CPI; amp: amplitude; e_re + j e_im = exp(j phase).
    Returns (cells ascending, field real, field imag, index of the strongest entry's scatterer per cell,
    ties to the first). Scratch: (n_r * n_d, 4) float64, any content; touched: uint8 flags, 0, left so."""
    n_cells = 0
    order = np.empty(4 * len(r) + 16, np.int64)
    for j in range(len(r)):
        n = max(1, int(np.ceil(abs(v1[j] - v0[j]) / dv)))
        a = amp[j] / np.sqrt(n)
        zr, zi = a * e_re[j], a * e_im[j]
        ri = min(int(np.rint(r[j] / dr)), n_r - 1)
        lo = min(v0[j], v1[j])
        for s in range(n):
            vs = lo + (s + 0.5) * dv if n > 1 else v[j]
            di = int(np.rint((_wrap(vs, vmax) + vmax) / dv)) % n_d
            c = ri * n_d + di
            if _add(scratch, touched, c, zr, zi, a, j):
                if n_cells == len(order):
                    grown = np.empty(2 * len(order), np.int64)
                    grown[:n_cells] = order[:n_cells]
                    order = grown
                order[n_cells] = c
                n_cells += 1
    return _collect(order[:n_cells], scratch, touched)


@kernel(I8_1D, F8_1D, I8_1D, I8, I8, F8, F8_2D_C, U1_1D_C)
def smear_cells(cells, power, best, n_r, n_d, side_lobe, scratch, touched):
    """Each cell's power spread over its 3x3 neighbourhood with the main-lobe weights (1 at the centre,
    side_lobe per axis off it; range neighbours beyond the map dropped, Doppler ones wrapping), summed in
    the order (cell, then range offset -1..1, then Doppler offset -1..1); each smeared cell is labelled
    with `best` of the cell contributing most (ties to the first contribution).
    Returns (smeared cells ascending, their power, their label). Scratch and touched as in `sweep_cells`."""
    n_out = 0
    order = np.empty(9 * len(cells), np.int64)
    for i in range(len(cells)):
        row, col = cells[i] // n_d, cells[i] % n_d
        for a in range(-1, 2):
            nr = row + a
            if nr < 0 or nr >= n_r:
                continue
            wa = 1.0 if a == 0 else side_lobe
            for b in range(-1, 2):
                x = power[i] * (wa * (1.0 if b == 0 else side_lobe))
                c = nr * n_d + (col + b) % n_d
                if touched[c] == 0:
                    touched[c] = 1
                    order[n_out] = c
                    n_out += 1
                    scratch[c, 0] = 0.0 + x
                    scratch[c, 2] = x
                    scratch[c, 3] = best[i]
                else:
                    scratch[c, 0] += x
                    if x > scratch[c, 2]:
                        scratch[c, 2] = x
                        scratch[c, 3] = best[i]
    out = _ascending(order[:n_out], touched)
    smeared = np.empty(n_out)
    lab = np.empty(n_out, np.int64)
    for k in range(n_out):
        c = out[k]
        smeared[k], lab[k] = scratch[c, 0], int(scratch[c, 3])
        touched[c] = 0
    return out, smeared, lab


@kernel(F8_2D_C, I8, I8, I8, I8)
def _box(sat, row, col, half, h):
    """Sum over the (2 half + 1)^2 box around (row, col) of the patch whose integral image is `sat`, rows
    clipped to the patch's h rows."""
    a = min(max(row - half, 0), h)
    b = min(max(row + half + 1, 0), h)
    c, d = col - half, col + half + 1
    return sat[b, d] - sat[a, d] - sat[b, c] + sat[a, c]


@kernel(I8_1D, F8_1D, I8, I8, I8, I8, F8_1D_C)
def ring_mean(cells, power, n_r, n_d, guard, outer, buf):
    """Mean power over the CA-CFAR training ring (outer box minus guard box, half-sizes `outer` and `guard`)
    around each cell: zero beyond the range axis, circular in Doppler. Box sums on an integral image of the
    patch that holds the cells plus the ring margin: the patch spans the cells' rows and the shortest
    circular arc of their Doppler columns. buf: float64 scratch of at least
    (n_r + 2 outer + 1) * (n_d + 2 outer + 1) elements, any content (a fresh array per call would cost page
    faults)."""
    n = len(cells)
    if n == 0:
        return np.zeros(0)
    rows = cells // n_d
    cols = cells % n_d
    # the shortest circular arc holding every column: start after the widest gap between occupied columns
    occupied = np.zeros(n_d, np.bool_)
    for k in range(n):
        occupied[cols[k]] = True
    first = -1
    prev = -1
    gap_best, start = -1, 0
    for c in range(n_d):
        if occupied[c]:
            if first < 0:
                first = c
            else:
                if c - prev > gap_best:
                    gap_best, start = c - prev, c
            prev = c
    if first + n_d - prev > gap_best:  # the gap that wraps, after the last occupied column
        gap_best, start = first + n_d - prev, first
    span = n_d - gap_best + 1
    r0 = rows.min() - outer
    c0 = start - outer
    h = rows.max() + outer + 1 - r0
    w = min(span + 2 * outer, n_d)
    pr = rows - r0
    pc = (cols - c0) % n_d
    if w == n_d:  # occupied all round the Doppler axis: unroll the wrap into margins on both sides
        patch = buf[:(h + 1) * (w + 2 * outer + 1)].reshape((h + 1, w + 2 * outer + 1))
        patch[:] = 0.0
        for k in range(n):
            patch[pr[k] + 1, pc[k] + outer + 1] = power[k]
        for i in range(1, h + 1):
            for j in range(outer):  # the columns before the first and after the last, circularly
                patch[i, 1 + j] = patch[i, 1 + outer + (j - outer) % n_d]
                patch[i, 1 + outer + n_d + j] = patch[i, 1 + outer + j % n_d]
        pc = pc + outer
    else:
        patch = buf[:(h + 1) * (w + 1)].reshape((h + 1, w + 1))
        patch[:] = 0.0
        for k in range(n):
            patch[pr[k] + 1, pc[k] + 1] = power[k]
    for i in range(1, patch.shape[0]):  # cumulative sums along rows, then along columns
        for j in range(patch.shape[1]):
            patch[i, j] += patch[i - 1, j]
    for j in range(1, patch.shape[1]):  # (rows inner: independent sums, no serial chain)
        for i in range(patch.shape[0]):
            patch[i, j] += patch[i, j - 1]
    big, small = 2 * outer + 1, 2 * guard + 1
    out = np.empty(n)
    for k in range(n):
        out[k] = (_box(patch, pr[k], pc[k], outer, h) - _box(patch, pr[k], pc[k], guard, h)) / (big * big - small * small)
    return out


@kernel(*(F8_1D,) * 12, F8)
def kinematics(x, y, z, vx, vy, ux, uy, rho, phi0, omega, path_factor, times, sensor_z):
    """Per scatterer (the model of `perception.scene.Scatterers`): path range and horizontal position at
    times[0], and radial velocity (positive receding, times the path factor) at each of `times`, in one
    pass: (range (N,), x (N,), y (N,), radial velocity (N, T)). The same operations as the Scatterers
    methods, bit for bit (the azimuth is left to numpy's arctan2, whose rounding differs from libm's)."""
    n, nt = len(x), len(times)
    rng = np.empty(n)
    hx = np.empty(n)
    hy = np.empty(n)
    vr = np.empty((n, nt))
    for i in range(n):
        for k in range(nt):
            t = times[k]
            phi = phi0[i] - omega[i] * t
            c = rho[i] * np.cos(phi)
            px = x[i] + vx[i] * t + ux[i] * c
            py = y[i] + vy[i] * t + uy[i] * c
            pz = z[i] + rho[i] * np.sin(phi)
            s = rho[i] * omega[i] * np.sin(phi0[i] - omega[i] * t)
            qx, qy = vx[i] + ux[i] * s, vy[i] + uy[i] * s
            dz = pz - sensor_z
            r = np.sqrt(px * px + py * py + dz * dz)
            vr[i, k] = path_factor[i] * (px * qx + py * qy) / max(r, 1e-9)
            if k == 0:
                rng[i] = r * path_factor[i]
                hx[i], hy[i] = px, py
    return rng, hx, hy, vr


@kernel(I8)
def _outputs(total):
    """The detection arrays of `dense_detections` / `peak_detections`: range, azimuth, Doppler, SNR, power
    (uninitialised), object_id, part, wheel_index (those of a false alarm)."""
    return (np.empty(total), np.empty(total), np.empty(total), np.empty(total), np.empty(total),
            np.full(total, -1, np.int32), np.full(total, 3, np.int8), np.full(total, -1, np.int8))  # 3: Part.CLUTTER


@kernel(GENERATOR, I8_1D, F8_1D, I8_1D, F8_1D, I4_1D, I1_1D, I1_1D, I8, I8, F8, I8, I8, I8, F8, F8, F8, F8, F8, F8,
        F8, F8, F8_2D_C, U1_1D_C, F8_1D_C)
def dense_detections(rng, occ, power, best, az, object_id, part, wheel_index, n_r, n_d, side_lobe, guard, outer,
                     n_virtual, threshold, dr, dv, vmax, beamwidth, azimuth_floor, fov_half, fa_mean, scratch, touched,
                     buf):
    """The dense model's decisions and measurements, drawing from `rng` in the order of the former numpy
    version: the main-lobe smear of the cells (`smear_cells`), the CA-CFAR decision of every smeared cell
    (the antenna-mean power from the non-central chi-square of L antennas' signal plus unit noise, against `threshold`
    times the noise estimate, unit noise plus the training ring's mean, `ring_mean`), the azimuth noise of
    the detections, then the false alarms (Poisson with mean `fa_mean`; SNR `threshold` plus the excess of a
    mean of n_virtual exponentials; uniform over the cells and the field of view).

    occ, power, best: the occupied cells ascending, their coherent power, their strongest scatterer; az and
    the labels per scatterer. Returns per detection, hits first: range, azimuth, Doppler, reported SNR
    (over the noise estimate) and cell power (over the thermal noise, linear), object_id, part, wheel_index."""
    cells, smeared, src = smear_cells(occ, power, best, n_r, n_d, side_lobe, scratch, touched)
    ring = ring_mean(cells, smeared, n_r, n_d, guard, outer, buf)
    g = np.sqrt(n_virtual)
    dof = 2 * n_virtual
    n = len(cells)
    hit = np.empty(n, np.bool_)
    snr_rep = np.empty(n)
    for k in range(n):
        measured = rng.noncentral_chisquare(dof, dof * smeared[k] / g) / dof
        noise = 1.0 + ring[k] / g
        hit[k] = measured > threshold * noise
        snr_rep[k] = measured / noise
    n_hit = hit.sum()
    az_noise = rng.normal(0.0, 1.0, n_hit)
    n_fa = rng.poisson(fa_mean)
    fa_excess = rng.exponential(1.0 / n_virtual, n_fa)
    fa_rows = rng.integers(0, n_r, n_fa)
    fa_az = rng.uniform(-fov_half, fov_half, n_fa)
    fa_cols = rng.integers(0, n_d, n_fa)
    total = n_hit + n_fa
    rng_m, az_m, dop, snr_out, power_out, oid, prt, whl = _outputs(total)
    i = 0
    for k in range(n):
        if hit[k]:
            c, s = cells[k], src[k]
            rng_m[i] = (c // n_d) * dr
            sigma = np.hypot(beamwidth / (1.6 * np.sqrt(2.0 * max(smeared[k], 1.0))), azimuth_floor)
            az_m[i] = az[s] + az_noise[i] * sigma
            dop[i] = (c % n_d) * dv - vmax
            snr_out[i], power_out[i] = snr_rep[k], smeared[k]
            oid[i], prt[i], whl[i] = object_id[s], part[s], wheel_index[s]
            i += 1
    for q in range(n_fa):
        snr_out[i] = power_out[i] = threshold + fa_excess[q]
        rng_m[i] = fa_rows[q] * dr
        az_m[i] = fa_az[q]
        dop[i] = fa_cols[q] * dv - vmax
        i += 1
    return rng_m, az_m, dop, snr_out, power_out, oid, prt, whl


@kernel(F8_2D_C, I8_2D, F8_1D_C)
def box_sums(p, sizes, buf):
    """Sum of `p` over a centred (odd rows x odd cols) box around every cell, one map per row of `sizes`:
    zero beyond the first (range) axis, circular along the second (Doppler). One integral image of the map
    padded by the largest half-sizes (`cfar.box_sums`, whose numpy version it replaced: the same sums in the
    same order). buf: float64 scratch of at least (n_r + 2 hr + 1) * (n_d + 2 hd + 1) elements, any content."""
    n_r, n_d = p.shape
    hr, hd = 0, 0
    for q in range(sizes.shape[0]):
        hr, hd = max(hr, sizes[q, 0] // 2), max(hd, sizes[q, 1] // 2)
    rows, cols = n_r + 2 * hr + 1, n_d + 2 * hd + 1
    sat = buf[:rows * cols].reshape((rows, cols))
    sat[:] = 0.0
    for i in range(n_r):
        row = sat[1 + hr + i]
        row[1 + hd:1 + hd + n_d] = p[i]
        for j in range(hd):  # the circular margins
            row[1 + j] = p[i, (j - hd) % n_d]
            row[1 + hd + n_d + j] = p[i, j % n_d]
    for i in range(1, rows):  # cumulative sums down the rows, then along them
        for j in range(cols):
            sat[i, j] += sat[i - 1, j]
    for j in range(1, cols):
        for i in range(rows):
            sat[i, j] += sat[i, j - 1]
    out = np.empty((sizes.shape[0], n_r, n_d))
    for q in range(sizes.shape[0]):
        a, b = sizes[q, 0] // 2, sizes[q, 1] // 2
        for i in range(n_r):
            r0, r1 = hr - a + i, hr + a + 1 + i
            for j in range(n_d):
                c0, c1 = hd - b + j, hd + b + 1 + j
                out[q, i, j] = sat[r1, c1] - sat[r0, c1] - sat[r1, c0] + sat[r0, c0]
    return out


@kernel(F8_1D, F8_1D, F8_1D, F8_1D, F8_1D, I8, I8, F8, F8, F8, F8_2D_C, U1_1D_C)
def point_cells(r, v, amp, e_re, e_im, n_r, n_d, dr, dv, vmax, scratch, touched):
    """Coherent sum per range-Doppler cell (the cell each scatterer's mid-CPI range and aliased radial velocity
    fall in; FFT bin i covers [i, i + 1) cells): (cells ascending, field real, field imag, index of the
    strongest scatterer per cell, ties to the first). Scratch and touched as in `sweep_cells`."""
    n_cells = 0
    order = np.empty(len(r) + 1, np.int64)
    for j in range(len(r)):
        ri = min(int(np.floor(r[j] / dr)), n_r - 1)
        di = int(np.floor((v[j] + vmax) / dv)) % n_d
        c = ri * n_d + di
        if _add(scratch, touched, c, amp[j] * e_re[j], amp[j] * e_im[j], amp[j], j):
            order[n_cells] = c
            n_cells += 1
    return _collect(order[:n_cells], scratch, touched)


@kernel(F8_2D_C, U1_1D_C, I8, I8, I8, I8, F8)
def _smeared(scratch, touched, n_r, n_d, row, col, side_lobe):
    """The main-lobe-smeared power at (row, col) of the map held in scratch[:, 0] where `touched` (0
    elsewhere): along range (zero beyond the map) then along Doppler (wrapping), as x * 1 + (x[-1] + x[+1])
    * side_lobe per axis."""
    q = np.empty(3)
    for k in range(3):
        c = (col + k - 1) % n_d
        here = scratch[row * n_d + c, 0] if touched[row * n_d + c] else 0.0
        below = scratch[(row - 1) * n_d + c, 0] if row > 0 and touched[(row - 1) * n_d + c] else 0.0
        above = scratch[(row + 1) * n_d + c, 0] if row < n_r - 1 and touched[(row + 1) * n_d + c] else 0.0
        q[k] = here * 1.0 + (below + above) * side_lobe
    return q[1] * 1.0 + (q[0] + q[2]) * side_lobe


@kernel(I8_1D, F8_1D, I8, I8, F8, F8_2D_C, U1_1D_C)
def smeared_peaks(occ, power, n_r, n_d, side_lobe, scratch, touched):
    """At the occupied cells (ascending) of a sparse power map: the main-lobe-smeared power (`_smeared`) and
    whether it is a positive maximum of the smeared map over the 3x3 neighbourhood (range neighbours clipped
    at the map's edges, Doppler ones wrapping; ties count as maxima), as the dense maps'
    `convolve1d` / `maximum_filter(mode=("nearest", "wrap"))` give. Scratch and touched as in `sweep_cells`."""
    n = len(occ)
    for k in range(n):
        scratch[occ[k], 0] = power[k]
        touched[occ[k]] = 1
    is_peak = np.zeros(n, np.bool_)
    here = np.empty(n)
    for k in range(n):
        row, col = occ[k] // n_d, occ[k] % n_d
        here[k] = _smeared(scratch, touched, n_r, n_d, row, col, side_lobe)
        top = here[k]
        for a in range(-1, 2):
            rr = min(max(row + a, 0), n_r - 1)
            for b in range(-1, 2):
                if a != 0 or b != 0:
                    top = max(top, _smeared(scratch, touched, n_r, n_d, rr, (col + b) % n_d, side_lobe))
        is_peak[k] = here[k] == top and here[k] > 0
    for k in range(n):
        touched[occ[k]] = 0
    return here, is_peak


@kernel(GENERATOR, I8_1D, F8_1D, I8_1D, F8_1D, F8_1D, F8_1D, I4_1D, I1_1D, I1_1D, I8, I8, F8, I8, I8, I8, F8, F8, F8,
        F8, F8, F8, F8, F8, F8_2D_C, U1_1D_C, F8_1D_C)
def peak_detections(rng, occ, power, best, r, v, az, object_id, part, wheel_index, n_r, n_d, side_lobe, guard, outer,
                    n_virtual, threshold, dr, dv, vmax, beamwidth, azimuth_floor, fov_half, fa_mean, scratch, touched,
                    buf):
    """The peak model's decisions and measurements (`detection.detect`, peaks="local-max"), drawing from `rng`
    in the order of the former numpy version: candidates are the occupied cells that are 3x3 maxima of the
    smeared map (range neighbours clipped at the edges, Doppler ones wrapping); the CA-CFAR decision on the
    ring mean of the unsmeared map times the smear's gain; then range, Doppler and azimuth noise
    (Cramér-Rao form plus the azimuth floor) and the false alarms (uniform within their cells).

    occ, power, best: the occupied cells ascending, their coherent power, their strongest scatterer; r, v, az
    and the labels per scatterer. Returns what `dense_detections` returns."""
    n = len(occ)
    snr, is_peak = smeared_peaks(occ, power, n_r, n_d, side_lobe, scratch, touched)
    ring_all = ring_mean(occ, power, n_r, n_d, guard, outer, buf)
    g = np.sqrt(n_virtual)
    dof = 2 * n_virtual
    gain = (1.0 + 2.0 * side_lobe) ** 2  # the smear keeps the ring's total power times this
    hit = np.zeros(n, np.bool_)
    snr_rep = np.empty(n)
    for k in range(n):
        if is_peak[k]:
            measured = rng.noncentral_chisquare(dof, dof * snr[k] / g) / dof
            noise = 1.0 + ring_all[k] * gain / g
            hit[k] = measured > threshold * noise
            snr_rep[k] = measured / noise
    n_hit = hit.sum()
    noise_r = rng.normal(0.0, 1.0, n_hit)
    noise_d = rng.normal(0.0, 1.0, n_hit)
    noise_a = rng.normal(0.0, 1.0, n_hit)
    n_fa = rng.poisson(fa_mean)
    fa_rows = rng.integers(0, n_r, n_fa)
    fa_r_frac = rng.random(n_fa)
    fa_cols = rng.integers(0, n_d, n_fa)
    fa_d_frac = rng.random(n_fa)
    fa_az = rng.uniform(-fov_half, fov_half, n_fa)
    fa_excess = rng.exponential(1.0 / n_virtual, n_fa)
    total = n_hit + n_fa
    rng_m, az_m, dop, snr_out, power_out, oid, prt, whl = _outputs(total)
    i = 0
    for k in range(n):
        if hit[k]:
            s = best[k]
            u = 1.0 / np.sqrt(2.0 * max(snr[k], 1.0))
            rng_m[i] = r[s] + noise_r[i] * dr * u / 1.8
            dop[i] = _wrap(v[s] + noise_d[i] * dv * u / 1.8, vmax)
            az_m[i] = az[s] + noise_a[i] * np.hypot(beamwidth * u / 1.6, azimuth_floor)
            snr_out[i], power_out[i] = snr_rep[k], snr[k]
            oid[i], prt[i], whl[i] = object_id[s], part[s], wheel_index[s]
            i += 1
    for q in range(n_fa):
        rng_m[i] = (fa_rows[q] + fa_r_frac[q]) * dr
        dop[i] = (fa_cols[q] + fa_d_frac[q]) * dv - vmax
        az_m[i] = fa_az[q]
        snr_out[i] = power_out[i] = threshold + fa_excess[q]
        i += 1
    return rng_m, az_m, dop, snr_out, power_out, oid, prt, whl
