"""Compiled (numba) cell arithmetic of the detection-fidelity model.

The dense model's cost is a few thousand scatterer-cell entries per frame; as numpy array passes it
was ~100 small calls (sorts, unique, bincount, integral images), ~2 ms a frame. These loops do the same
floating-point operations in the same order (sums in scatterer order, ties to the first entry, the same
integral image), so the model's output is unchanged (tests/perception/radar/test_radar_speed_equivalence.py
keeps the numpy version as the reference): bit for bit but for arctan2, the complex modulus and log10, whose
numpy SIMD versions round differently from libm's in the last bit (`detection_frame` makes a sensor's frame
one call, so those are libm's too); the kernels' cos, sin, exp and hypot give numpy's values here.

The range-Doppler cell table is sparse: an int32 slot per cell (0: empty, else the row + 1 of the
call's own accumulator array, in the order the cells were first hit) and a uint8 touched flag per cell
(scanned eight at a time for the ascending order), allocated once per thread and map size
(`detection._scratch_maps`: 640 kB for the RDL map, which stays in the cache, where a map of the
accumulators themselves, 4 MB, did not), passed in zeroed and left zeroed.

The signal chain's kernels (the non-uniform FFT's spreading, the block's signal, the cube's thermal noise)
and the vectorisable math they use live here too: numba's on-disk cache checks only the caller's file, so a
helper kept in another module could change without its callers being recompiled.
"""

from __future__ import annotations

import math

import numpy as np
from numba import types
from numba.extending import intrinsic

from perception.jit import (
    F4_1D_C,
    F4_2D,
    F4_2D_C,
    F4_3D_C,
    F8,
    F8_1D,
    F8_1D_C,
    F8_1D_RO,
    F8_2D_C,
    GENERATOR,
    I1_1D,
    I4_1D,
    I4_1D_C,
    I8,
    I8_1D,
    I8_2D,
    U1_1D_C,
    helper,
    kernel,
)
from perception.types import POINT_DTYPE


@kernel(I8_1D, I8, I8)
def _radix_sorted(values, lo, hi):
    """`values` (in [lo, hi]) ascending: a least-significant-digit radix sort of values - lo, a byte a pass."""
    n = len(values)
    a = values - lo
    b = np.empty(n, np.int64)
    count = np.empty(257, np.int64)
    shift = 0
    while (hi - lo) >> shift > 0 or shift == 0:
        count[:] = 0
        for i in range(n):
            count[((a[i] >> shift) & 255) + 1] += 1
        for d in range(256):
            count[d + 1] += count[d]
        for i in range(n):
            d = (a[i] >> shift) & 255
            b[count[d]] = a[i]
            count[d] += 1
        a, b = b, a
        shift += 8
    return a + lo


@kernel(I8_1D, U1_1D_C)
def _ascending(cells, touched):
    """The distinct cells of `cells`, each flagged in the uint8 map `touched` (its length a multiple of 8), in
    ascending order: a scan of the flags over their span, eight at a time (a car's cells lie in a few dozen
    range rows), or a radix sort when the span has more words than twice the cells (a car and its double-bounce
    ghosts: the scan's branch per word then costs more)."""
    n = len(cells)
    if n == 0:
        return cells.copy()
    lo, hi = cells.min(), cells.max()
    if hi - lo > 16 * n:
        return _radix_sorted(cells, lo, hi)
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


@kernel(I8, I8)
def _mod(i, n):
    """Python's i % n (n > 0), without an integer division where one period up or down is enough: the cell
    loops' divisions by the map's width cost more than the rest of their work."""
    if 0 <= i < n:
        return i
    if n <= i < 2 * n:
        return i - n
    if -n <= i < 0:
        return i + n
    return i % n


@kernel(I8_1D, F8_1D, F8_1D, F8_1D, I8_1D, I4_1D_C, U1_1D_C)
def _accumulate(cell, zr, zi, a, j, slots, touched):
    """The cell table: entries (cell, field zr + j zi, amplitude a, label j) summed per cell in entry order
    (a cell's first entry as a sum from 0, bit for bit), keeping the label of the strongest entry (ties to the
    first). Returns (cells ascending, field real, field imag, label). One pass over all entries of a frame:
    a helper call per entry would cost more than the entry (numba counts the references of the arrays passed).
    slots: int32 per cell, touched: uint8 flags per cell (`detection._scratch_maps`), 0, left so."""
    n = len(cell)
    acc = np.empty((n, 4))  # re, im, strongest amplitude, its label: one row per cell, in first-hit order
    order = np.empty(n, np.int64)
    n_cells = 0
    for e in range(n):
        c = cell[e]
        k = slots[c] - 1
        if k < 0:
            slots[c] = n_cells + 1
            touched[c] = 1
            order[n_cells] = c
            acc[n_cells, 0] = 0.0 + zr[e]
            acc[n_cells, 1] = 0.0 + zi[e]
            acc[n_cells, 2] = a[e]
            acc[n_cells, 3] = j[e]
            n_cells += 1
        else:
            acc[k, 0] += zr[e]
            acc[k, 1] += zi[e]
            if a[e] > acc[k, 2]:
                acc[k, 2] = a[e]
                acc[k, 3] = j[e]
    cells = _ascending(order[:n_cells], touched)
    f_re = np.empty(n_cells)
    f_im = np.empty(n_cells)
    label = np.empty(n_cells, np.int64)
    for k in range(n_cells):
        c = cells[k]
        q = slots[c] - 1
        f_re[k], f_im[k], label[k] = acc[q, 0], acc[q, 1], int(acc[q, 3])
        touched[c] = 0
        slots[c] = 0
    return cells, f_re, f_im, label


@kernel(F8_1D, F8_1D, F8_1D, F8_1D, F8_1D, F8_1D, F8_1D, I8, I8, F8, F8, F8, I4_1D_C, U1_1D_C)
def sweep_cells(r, v, v0, v1, amp, e_re, e_im, n_r, n_d, dr, dv, vmax, slots, touched):
    """Coherent sum per range-Doppler cell of the scatterers, each spread over the Doppler cells its
    rotation sweeps during the CPI (v0 -> v1, over cells of width dv; amplitude / sqrt(n) in each of n).

    r, v: range and (aliased) radial velocity at mid-CPI; v0, v1: radial velocity at a quarter and three
    quarters of the CPI; amp: amplitude; e_re + j e_im = exp(j phase).
    Returns (cells ascending, field real, field imag, index of the strongest entry's scatterer per cell,
    ties to the first). Slots and touched as in `_accumulate`."""
    total = 0
    for j in range(len(r)):
        total += max(1, int(np.ceil(abs(v1[j] - v0[j]) / dv)))
    cell, zr, zi, a, src = np.empty(total, np.int64), np.empty(total), np.empty(total), np.empty(total), \
        np.empty(total, np.int64)
    e = 0
    for j in range(len(r)):
        n = max(1, int(np.ceil(abs(v1[j] - v0[j]) / dv)))
        aj = amp[j] / np.sqrt(n)
        ri = min(int(np.rint(r[j] / dr)), n_r - 1)
        lo = min(v0[j], v1[j])
        for s in range(n):
            vs = lo + (s + 0.5) * dv if n > 1 else v[j]
            cell[e] = ri * n_d + _mod(int(np.rint((_wrap(vs, vmax) + vmax) / dv)), n_d)
            zr[e], zi[e], a[e], src[e] = aj * e_re[j], aj * e_im[j], aj, j
            e += 1
    return _accumulate(cell, zr, zi, a, src, slots, touched)


@kernel(I8_1D, I8)
def _arc(cols, n_d):
    """(first column, length) of the shortest circular arc of the Doppler axis holding every one of `cols`
    (non-empty): it starts after the widest gap between occupied columns."""
    occupied = np.zeros(n_d, np.bool_)
    for k in range(len(cols)):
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
    return start, n_d - gap_best + 1


@kernel(I8_1D, F8_1D, I8_1D, I8, I8, F8)
def smear_cells(cells, power, best, n_r, n_d, side_lobe):
    """Each cell's power spread over its 3x3 neighbourhood with the main-lobe weights (1 at the centre,
    side_lobe per axis off it; range neighbours beyond the map dropped, Doppler ones wrapping), summed in
    the order (cell, then range offset -1..1, then Doppler offset -1..1); each smeared cell is labelled
    with `best` of the cell contributing most (ties to the first contribution). cells: distinct and
    ascending (`_accumulate`'s output), power: non-negative (|field|^2).
    Returns (smeared cells ascending, their rows, their columns, their power, their label).

    One smeared row at a time: the cells of the rows above, at and below it (ascending, so in that order)
    scatter into dense accumulators of the row over the cells' shortest Doppler arc, one cell wider each way
    (each smeared cell gets its contributions in the order above, its sum from 0), which are then read out in
    ascending map order and reset. Only the nine contributions of each cell are added, in the L1 cache, with no
    cell table (a gather reads nine, mostly empty, sources per smeared cell)."""
    n = len(cells)
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64)
    rows = cells // n_d
    cols = cells - rows * n_d
    r0, r1 = max(rows[0] - 1, 0), min(rows[n - 1] + 1, n_r - 1)
    start, span = _arc(cols, n_d)
    c0, w = (0, n_d) if span + 2 >= n_d else (_mod(start - 1, n_d), span + 2)
    wrap = c0 + w - n_d if c0 + w > n_d else 0
    h = r1 - r0 + 1
    first = np.empty(h + 1, np.int64)  # the cells of map row r0 + k: first[k] .. first[k + 1] - 1
    i = 0
    for k in range(h + 1):
        while i < n and rows[i] < r0 + k:
            i += 1
        first[k] = i
    pcol = np.empty(n, np.int64)  # (patch columns)
    for i in range(n):
        pcol[i] = _mod(cols[i] - c0, n_d)
    wp = -(-w // 8) * 8  # the flags in whole 8-byte words, scanned a word at a time
    total, top, top_label = np.zeros(w), np.full(w, -1.0), np.full(w, -1, np.int64)
    mark = np.zeros(wp, np.uint8)
    words = mark.view(np.uint64)
    at = np.empty(wp + 1, np.int64)
    cap = 9 * n
    out, out_row, out_col = np.empty(cap, np.int64), np.empty(cap, np.int64), np.empty(cap, np.int64)
    smeared = np.empty(cap)
    label = np.empty(cap, np.int64)
    m = 0
    for k in range(h):
        row = r0 + k
        lo, hi = w, -1  # the patch columns scattered to
        for src_row in range(max(row - 1, r0), min(row + 1, r1) + 1):
            q = src_row - r0
            if first[q] == first[q + 1]:
                continue
            wa = 1.0 if src_row == row else side_lobe
            for i in range(first[q], first[q + 1]):
                x0, lab = power[i], best[i]
                for b in range(-1, 2):
                    pc = _mod(cols[i] + b - c0, n_d)
                    x = x0 * (wa * (1.0 if b == 0 else side_lobe))
                    total[pc] += x
                    better = x > top[pc]
                    top[pc] = x if better else top[pc]
                    top_label[pc] = lab if better else top_label[pc]
                    mark[pc] = 1
            lo, hi = min(lo, pcol[first[q]]), max(hi, pcol[first[q + 1] - 1])
        if hi < 0:
            continue
        # the row's smeared cells in ascending map order (patch columns past the map's last column first when
        # the arc wraps), compacted without a branch per cell: the flags are a random pattern a branch would
        # mispredict
        j = 0
        if wrap == 0:  # patch columns in map order: the words the row's cells reach, the empty ones skipped
            if w == n_d:  # (the whole axis: a neighbour may wrap to the other end)
                lo, hi = 1, w - 2
            for qw in range(max(lo - 1, 0) // 8, min(hi + 1, w - 1) // 8 + 1):
                if words[qw] != 0:
                    for pc in range(8 * qw, 8 * qw + 8):
                        at[j] = pc
                        j += mark[pc]
        else:
            for c in range(w):
                pc = (w - wrap + c) if c < wrap else c - wrap
                at[j] = pc
                j += mark[pc]
        for t in range(j):
            pc = at[t]
            col = _mod(c0 + pc, n_d)
            out[m], out_row[m], out_col[m], smeared[m], label[m] = row * n_d + col, row, col, total[pc], top_label[pc]
            total[pc], top[pc], top_label[pc], mark[pc] = 0.0, -1.0, -1, 0
            m += 1
    return out[:m], out_row[:m], out_col[:m], smeared[:m], label[:m]


@kernel(F8_2D_C)
def _integral_image(a):
    """In place: the cumulative sums of `a` down its rows, then along them (each element gets the same sums
    in the same order as two plain passes). The second pass runs 32 rows at a time: independent chains
    whose columns stay in the L1 cache, where a pass down whole columns strides through the map (measured:
    1.5x faster on the RDL map, the same on a car's CFAR patch)."""
    h, w = a.shape
    for i in range(1, h):
        for j in range(w):
            a[i, j] += a[i - 1, j]
    for i0 in range(0, h, 32):
        i1 = min(i0 + 32, h)
        for j in range(1, w):
            for i in range(i0, i1):
                a[i, j] += a[i, j - 1]


@kernel(F8_2D_C, I8_1D, I8_1D, I8_1D, I8, I8)
def _boxes(sat, live_rows, rows, cols, half, h):
    """Sums over the (2 half + 1)^2 boxes around (rows[k], cols[k]) of the patch whose integral image is `sat`,
    rows clipped to the patch's h rows; `sat` holds the patch's rows up to each padded row r at row
    live_rows[r]."""
    out = np.empty(len(rows))
    for k in range(len(rows)):
        a = live_rows[min(max(rows[k] - half, 0), h)]
        b = live_rows[min(max(rows[k] + half + 1, 0), h)]
        c, d = cols[k] - half, cols[k] + half + 1
        out[k] = sat[b, d] - sat[a, d] - sat[b, c] + sat[a, c]
    return out


@kernel(I8_1D, I8_1D, F8_1D, I8, I8, I8, F8_1D_C)
def _ring(rows, cols, power, n_d, guard, outer, buf):
    """`ring_mean` of the cells at (rows, cols).

    The integral image keeps the patch's occupied rows only: an empty row adds zeros to the column sums
    (exactly: the sums are never -0.0), so its integral-image row equals the one above, bit for bit, and its
    corners are read there (the patch of a car and its double-bounce ghosts is mostly empty rows)."""
    n = len(rows)
    if n == 0:
        return np.zeros(0)
    start, span = _arc(cols, n_d)
    r0 = rows.min() - outer
    c0 = start - outer
    h = rows.max() + outer + 1 - r0
    w = min(span + 2 * outer, n_d)
    pr = rows - r0
    pc = np.empty(n, np.int64)
    for k in range(n):
        pc[k] = _mod(cols[k] - c0, n_d)
    live_rows = np.zeros(h + 1, np.int64)  # padded row (0: the zero row) -> its row in the kept image
    for k in range(n):
        live_rows[pr[k] + 1] = 1
    for i in range(1, h + 1):
        live_rows[i] += live_rows[i - 1]
    kept = live_rows[h] + 1
    if w == n_d:  # occupied all round the Doppler axis: unroll the wrap into margins on both sides
        patch = buf[:kept * (w + 2 * outer + 1)].reshape((kept, w + 2 * outer + 1))
        patch[:] = 0.0
        for k in range(n):
            patch[live_rows[pr[k] + 1], pc[k] + outer + 1] = power[k]
        for i in range(1, kept):
            for j in range(outer):  # the columns before the first and after the last, circularly
                patch[i, 1 + j] = patch[i, 1 + outer + (j - outer) % n_d]
                patch[i, 1 + outer + n_d + j] = patch[i, 1 + outer + j % n_d]
        pc = pc + outer
    else:
        patch = buf[:kept * (w + 1)].reshape((kept, w + 1))
        patch[:] = 0.0
        for k in range(n):
            patch[live_rows[pr[k] + 1], pc[k] + 1] = power[k]
    _integral_image(patch)
    big, small = 2 * outer + 1, 2 * guard + 1
    return ((_boxes(patch, live_rows, pr, pc, outer, h) - _boxes(patch, live_rows, pr, pc, guard, h))
            / (big * big - small * small))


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
    return _ring(cells // n_d, cells % n_d, power, n_d, guard, outer, buf)


# --------------------------------------------------------------------------- vectorisable math
# numba has no vector math library here: a loop that calls libm's sin, cos, exp or log runs one element at a
# time. These helpers are polynomials and integer arithmetic only, so that LLVM vectorises the loops that
# inline them (in kernels compiled with `kernel(..., vectorised=True)`: no branch per division).
#
# - `sincos(x)`: float64, Cody-Waite reduction by pi/2 (two-part constant, fdlibm's), Taylor polynomials on
#   [-pi/4, pi/4]; within 1e-15 of libm for |x| < 1.6e6 = 2^20 pi/2, where n pi/2's first part stays exact
#   (tests/perception/radar/test_radar_math.py; the spreading's phases pass it only beyond ~500 m of path range, and
#   there the error stays below float32 rounding).
# - `philox4x32(c0, c1, c2, c3, k0, k1)`: Philox4x32-10 (Salmon et al., "Parallel random numbers: as easy
#   as 1, 2, 3", SC 2011), the 32-bit words held in uint64; checked against Random123's known answers.
# - `normal_pair(a, b)`: two independent standard normals from two 32-bit words (Box-Muller):
#   |z|^2 / 2 = -ln u with u = (a // 2^8 + 1) / 2^24 in (0, 1] (so |z|^2 is cut at 2 ln 2^24 = 33.3,
#   a tail probability of 6e-8), the angle from 25 of b's bits: 2 for the quadrant, 23 within it.
# - `fill_normal(out, key, std)`: out[i] i.i.d. N(0, std^2) float32 from Philox with the 64-bit `key`,
#   counter i // 4: the same key gives the same samples, bit for bit, on any machine (no libm, no FMA
#   contraction).


def _bitcast(source, target):
    """An intrinsic that reinterprets a `source` scalar's bits as a `target` scalar of the same width (LLVM
    bitcast)."""

    @intrinsic
    def cast(typingctx, x):
        if x != source:
            return None

        def codegen(context, builder, sig, args):
            return builder.bitcast(args[0], context.get_value_type(target))

        return target(source), codegen

    return cast


_f32_bits = _bitcast(types.float32, types.int32)  # the IEEE-754 bits of a float32
_bits_f32 = _bitcast(types.int32, types.float32)  # the float32 of those bits


_PIO2_1 = 1.57079632673412561417e+00  # the first 33 bits of pi/2 (n * _PIO2_1 is exact for |n| < 2^20)
_PIO2_1T = 6.07710050650619224932e-11  # pi/2 - _PIO2_1
_TWO_OVER_PI = 2.0 / math.pi


@helper(inline_ir=True)
def sincos(x):
    """(sin x, cos x) of a float64."""
    n = np.floor(x * _TWO_OVER_PI + 0.5)
    r = (x - n * _PIO2_1) - n * _PIO2_1T  # in [-pi/4, pi/4]
    r2 = r * r
    # Taylor series to r^15 / 15! and r^16 / 16!: truncation below 1e-16 on [-pi/4, pi/4]
    s = r + r * r2 * (-1.0 / 6 + r2 * (1.0 / 120 + r2 * (-1.0 / 5040 + r2 * (1.0 / 362880 + r2 * (
        -1.0 / 39916800 + r2 * (1.0 / 6227020800 + r2 * (-1.0 / 1307674368000)))))))
    c = 1.0 + r2 * (-0.5 + r2 * (1.0 / 24 + r2 * (-1.0 / 720 + r2 * (1.0 / 40320 + r2 * (-1.0 / 3628800 + r2 * (
        1.0 / 479001600 + r2 * (-1.0 / 87178291200 + r2 * (1.0 / 20922789888000))))))))
    odd, sign_s, sign_c = _quadrant(np.int64(n))
    return _by_quadrant(s, c, np.float64(odd), np.float64(1 - odd), np.float64(sign_s), np.float64(sign_c))


@helper(inline_ir=True)
def _by_quadrant(s, c, odd, even, sign_s, sign_c):
    """(sin, cos) of q pi/2 + r from s = sin r, c = cos r and q's `_quadrant` factors: products with 0, 1 and -1
    instead of branches (a conditional expression is a branch to numba, and keeps a loop from vectorising);
    exact."""
    return sign_s * (s * even + c * odd), sign_c * (c * even + s * odd)


@helper(inline_ir=True)
def _quadrant(q):
    """Integer factors of `_by_quadrant` for quadrant q (any integer; its value mod 4 counts): whether q is odd,
    the sign of the sine (+ for q = 0, 1) and of the cosine (+ for q = 0, 3)."""
    return q & 1, 1 - 2 * ((q >> 1) & 1), 1 - 2 * ((q ^ (q >> 1)) & 1)


_M0, _M1 = np.uint64(0xD2511F53), np.uint64(0xCD9E8D57)
_W0, _W1 = np.uint64(0x9E3779B9), np.uint64(0xBB67AE85)
_LOW = np.uint64(0xFFFFFFFF)
_SHIFT = np.uint64(32)


@helper(inline_ir=True)
def philox4x32(c0, c1, c2, c3, k0, k1):
    """Philox4x32-10 of the counter (c0, c1, c2, c3) under the key (k0, k1): four 32-bit words, each held in
    a uint64 (arguments and results)."""
    for _ in range(10):
        p0 = _M0 * c0
        p1 = _M1 * c2
        c0, c1, c2, c3 = (p1 >> _SHIFT) ^ c1 ^ k0, p1 & _LOW, (p0 >> _SHIFT) ^ c3 ^ k1, p0 & _LOW
        k0 = (k0 + _W0) & _LOW
        k1 = (k1 + _W1) & _LOW
    return c0, c1, c2, c3


_F = np.float32
_LN2 = math.log(2.0)


@helper(inline_ir=True)
def normal_pair(a, b):
    """Two independent N(0, 1) float32 samples from the 32-bit words a, b (uint64): Box-Muller (module
    docstring)."""
    k = _F(np.int32(a >> np.uint64(8)) + np.int32(1))  # 1 .. 2^24, exact
    bits = _f32_bits(k)
    e = (bits >> np.int32(23)) - np.int32(127)
    m = _bits_f32(np.int32((bits & np.int32(0x007FFFFF)) | np.int32(0x3F800000)))  # k = m 2^e, m in [1, 2)
    s = (m - _F(1.0)) / (m + _F(1.0))  # ln m = 2 atanh(s), s in [0, 1/3): series to s^13 (truncation 1e-8)
    s2 = s * s
    ln_m = _F(2.0) * s * (_F(1.0) + s2 * (_F(1.0 / 3) + s2 * (_F(1.0 / 5) + s2 * (_F(1.0 / 7) + s2 * (
        _F(1.0 / 9) + s2 * (_F(1.0 / 11) + s2 * _F(1.0 / 13)))))))
    minus_ln_u = _F(np.int32(24) - e) * _F(_LN2) - ln_m
    r = np.sqrt(_F(2.0) * max(minus_ln_u, _F(0.0)))  # (rounding must not make it a hair below 0)
    q = np.int32(b & np.uint64(3))
    f = _F(np.int32(b >> np.uint64(9))) * _F(1.0 / 8388608.0)  # [0, 1)
    phi = _F(math.pi / 4) * (_F(2.0) * f - _F(1.0))  # the angle is q pi/2 + phi, uniform on the circle
    p2 = phi * phi
    sn = phi * (_F(1.0) - p2 * _F(1 / 6) * (_F(1.0) - p2 * _F(1 / 20) * (_F(1.0) - p2 * _F(1 / 42) * (
        _F(1.0) - p2 * _F(1 / 72)))))
    cs = _F(1.0) - p2 * _F(0.5) * (_F(1.0) - p2 * _F(1 / 12) * (_F(1.0) - p2 * _F(1 / 30) * (
        _F(1.0) - p2 * _F(1 / 56) * (_F(1.0) - p2 * _F(1 / 90)))))
    odd, sign_s, sign_c = _quadrant(q)
    y, x = _by_quadrant(sn, cs, _F(odd), _F(1 - odd), _F(sign_s), _F(sign_c))
    return r * x, r * y


@helper(inline_ir=True)
def _philox_normals(out, counter0, k0, k1, scale):
    """out (a whole number of fours of float32): the N(0, scale^2) samples of the counters counter0, counter0 + 1,
    ..., in two vectorised passes: the words into `out` (as uint32), then each pair of words turned into two
    samples in place."""
    words = out.view(np.uint32)
    for i in range(len(out) // 4):
        c = np.uint64(counter0 + i)
        a0, a1, a2, a3 = philox4x32(c & _LOW, c >> _SHIFT, np.uint64(0), np.uint64(0), k0, k1)
        words[4 * i], words[4 * i + 1], words[4 * i + 2], words[4 * i + 3] = a0, a1, a2, a3
    for p in range(len(out) // 2):
        g0, g1 = normal_pair(np.uint64(words[2 * p]), np.uint64(words[2 * p + 1]))
        out[2 * p], out[2 * p + 1] = g0 * scale, g1 * scale


@kernel(F4_1D_C, I8, F8, vectorised=True)
def fill_normal(out, key, std):
    """Fill `out` with i.i.d. N(0, std^2) samples: Philox4x32-10 under `key` (its 64 bits as the two key words)
    at counters 0, 1, ..., four samples per counter (two `normal_pair`s, times std in float32)."""
    k0, k1 = np.uint64(key) & _LOW, (np.uint64(key) >> _SHIFT) & _LOW
    n, scale = len(out), _F(std)
    whole = n - n % 4
    _philox_normals(out[:whole], 0, k0, k1, scale)
    if whole < n:  # the last counter's samples beyond the last whole four
        tail = np.empty(4, np.float32)
        _philox_normals(tail, whole // 4, k0, k1, scale)
        out[whole:] = tail[:n - whole]


@helper(inline_ir=True)
def position(x, y, z, vx, vy, ux, uy, rho, cos_phi, sin_phi, t):
    """Position of a scatterer of `perception.scene.Scatterers` at time t, given the cosine and sine of its
    wheel angle phi = phi0 - omega t (a body point, rho = 0, multiplies them by 0: finite, as the Scatterers
    methods need them too): the compiled home of the model's positions, for `motion` and for the spreading,
    which takes the sines from `sincos`."""
    rc = rho * cos_phi
    return x + vx * t + ux * rc, y + vy * t + uy * rc, z + rho * sin_phi


@helper
def motion(x, y, z, vx, vy, ux, uy, rho, phi0, omega, t):
    """One scatterer of `perception.scene.Scatterers` at time t: position (x, y, z) and horizontal velocity
    (vx, vy), the compiled home of its model (a body point, rho = 0, has no rotation terms: no sines)."""
    if rho == 0.0:
        return x + vx * t, y + vy * t, z, vx, vy
    phi = phi0 - omega * t
    sp = np.sin(phi)
    s = rho * omega * sp
    px, py, pz = position(x, y, z, vx, vy, ux, uy, rho, np.cos(phi), sp, t)
    return px, py, pz, vx + ux * s, vy + uy * s


@kernel(*(F8_1D,) * 12, F8)
def kinematics(x, y, z, vx, vy, ux, uy, rho, phi0, omega, path_factor, times, sensor_z):
    """Per scatterer (the model of `perception.scene.Scatterers`): path range at each of `times`, horizontal
    position at times[0], and radial velocity (positive receding, times the path factor) at each of `times`, in
    one pass: (range (N, T), x (N,), y (N,), radial velocity (N, T)). The same operations as the Scatterers
    methods, bit for bit (the azimuth is left to the caller: numpy's arctan2 and libm's round differently), but for
    the sign of a zero: a body point skips its rotation terms, so a velocity of -0.0 (static clutter seen from
    a standing ego) stays -0.0 where their +0.0 made it +0.0; the aliased velocity is the same."""
    n, nt = len(x), len(times)
    rng = np.empty((n, nt))
    hx = np.empty(n)
    hy = np.empty(n)
    vr = np.empty((n, nt))
    for i in range(n):
        for k in range(nt):
            px, py, pz, qx, qy = motion(x[i], y[i], z[i], vx[i], vy[i], ux[i], uy[i], rho[i], phi0[i], omega[i],
                                        times[k])
            dz = pz - sensor_z
            r = np.sqrt(px * px + py * py + dz * dz)
            vr[i, k] = path_factor[i] * (px * qx + py * qy) / max(r, 1e-9)
            rng[i, k] = r * path_factor[i]
            if k == 0:
                hx[i], hy[i] = px, py
    return rng, hx, hy, vr


@kernel(F8_1D, F8_2D_C, F8_1D, F8_1D, F8_1D, I4_1D, I1_1D, I1_1D, F8, F8, F8)
def visible(r, vr, az, amp, phase, object_id, part, wheel_index, max_range, fov_half, vmax):
    """The scatterers a detection model sees (amplitude > 0, range < max_range, |azimuth| <= fov_half), in
    order: (range, radial velocity at times[0] aliased into [-vmax, vmax), azimuth, amplitude,
    cos and sin of the phase (numpy's exp(j phase), bit for bit), radial velocity at every time (N, T),
    object_id, part, wheel_index)."""
    n = 0
    idx = np.empty(len(r), np.int64)
    for i in range(len(r)):
        if amp[i] > 0 and r[i] < max_range and abs(az[i]) <= fov_half:
            idx[n] = i
            n += 1
    idx = idx[:n]
    out_r, out_v, out_az, out_amp, e_re, e_im = (np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n),
                                                 np.empty(n))
    out_vr = np.empty((n, vr.shape[1]))
    oid, prt, whl = np.empty(n, np.int32), np.empty(n, np.int8), np.empty(n, np.int8)
    for j in range(n):
        i = idx[j]
        out_r[j], out_az[j], out_amp[j] = r[i], az[i], amp[i]
        out_v[j] = _wrap(vr[i, 0], vmax)
        out_vr[j] = vr[i]
        e_re[j], e_im[j] = np.cos(phase[i]), np.sin(phase[i])
        oid[j], prt[j], whl[j] = object_id[i], part[i], wheel_index[i]
    return out_r, out_v, out_az, out_amp, e_re, e_im, out_vr, oid, prt, whl


@kernel(F8_1D, F8_1D, F8_1D, F8_1D, F8_1D, I4_1D, I1_1D, I1_1D, F8, F8, F8, F8, I8)
def fused_points(range_m, az, dop, rcs, snr, object_id, part, wheel_index, mount_x, mount_y, cos_yaw, sin_yaw,
                 sensor):
    """One sensor's detections as PointCloud records (`perception.types.POINT_DTYPE`), positions in the
    set-up's frame: the mount's pose applied to (range cos az, range sin az)."""
    out = np.zeros(len(range_m), POINT_DTYPE)
    for i in range(len(range_m)):
        xl, yl = range_m[i] * np.cos(az[i]), range_m[i] * np.sin(az[i])
        p = out[i]
        p.x, p.y = mount_x + cos_yaw * xl - sin_yaw * yl, mount_y + sin_yaw * xl + cos_yaw * yl
        p.range, p.azimuth, p.doppler, p.rcs, p.snr = range_m[i], az[i], dop[i], rcs[i], snr[i]
        p.object_id, p.part, p.wheel_index, p.sensor = object_id[i], part[i], wheel_index[i], sensor
    return out


@kernel(F8_1D, F8_1D, F8_1D, F8_2D_C, F8_2D_C, F8_1D, F4_1D_C, F8, F8, F8, F8, vectorised=True)
def label_detections(det_range, det_doppler, det_azimuth, ranges, velocities, azimuth, log_amplitude, dr, dv,
                     beamwidth, vmax):
    """Ground truth of each detection (the signal chain's `simulator._labels`): the scatterer with the largest
    score log(amplitude) - d^2 / 2, d^2 the squared distance in cells from the detection to the scatterer's
    range interval and (aliased) radial-velocity interval over the frame (ranges, velocities: (N, T)) plus
    its azimuth offset in beamwidths; float32 as the numpy version computed it, ties to the first. Returns
    (that scatterer per detection, whether it lies within ~2 cells in range and Doppler: d^2 < 8)."""
    n_sc, nt = ranges.shape
    lo_r, hi_r = np.empty(n_sc, np.float32), np.empty(n_sc, np.float32)
    lo_v, hi_v = np.empty(n_sc, np.float32), np.empty(n_sc, np.float32)
    az = np.empty(n_sc, np.float32)
    for j in range(n_sc):
        r0, r1 = ranges[j, 0], ranges[j, 0]
        v0 = v1 = _wrap(velocities[j, 0], vmax)
        for k in range(1, nt):
            r0, r1 = min(r0, ranges[j, k]), max(r1, ranges[j, k])
            v = _wrap(velocities[j, k], vmax)
            v0, v1 = min(v0, v), max(v1, v)
        lo_r[j], hi_r[j] = np.float32(r0 / dr), np.float32(r1 / dr)
        lo_v[j], hi_v[j] = np.float32(v0 / dv), np.float32(v1 / dv)
        az[j] = np.float32(azimuth[j] / beamwidth)
    n = len(det_range)
    best = np.zeros(n, np.int64)
    explained = np.zeros(n, np.bool_)
    zero, half = np.float32(0.0), np.float32(-0.5)
    cost, dist = np.empty(n_sc, np.float32), np.empty(n_sc, np.float32)
    for i in range(n):
        rv, vv = np.float32(det_range[i] / dr), np.float32(det_doppler[i] / dv)
        a = np.float32(det_azimuth[i] / beamwidth)
        # the scores in a vectorised pass, then the first maximum (a running maximum with its branch in the
        # same loop kept it scalar: 2.8x slower, the same choice)
        for j in range(n_sc):
            g = max(max(lo_r[j] - rv, rv - hi_r[j]), zero)
            h = max(max(lo_v[j] - vv, vv - hi_v[j]), zero)
            dist[j] = g * g + h * h
            da = a - az[j]
            cost[j] = (da * da + dist[j]) * half + log_amplitude[j]
        top, k = -np.inf, 0
        for j in range(n_sc):
            if cost[j] > top:
                top, k = cost[j], j
        best[i] = k
        explained[i] = dist[k] < 8.0
    return best, explained


@kernel(*(F8_1D_C,) * 11, F4_1D_C, F8_1D_C, F4_2D_C, F4_2D_C, F8_1D_C, F8, F8, F8, I8, I8, F4_2D_C, F4_2D_C, I8,
        vectorised=True)
def spread_tones(x, y, z, vx, vy, ux, uy, rho, phi0, omega, path_factor, amp, phase0, ant, ant_j, times, sensor_z, beat,
                 phase_per_m, half_ns, grid, kernel_poly, ext, bc):
    """The type-1 spreading of `cube._CubeJob._fast_time_sums`, accumulated into `ext` (the block's extended grid,
    (L + 2w) x bc rows of K complex64 as 2K interleaved float32, zeroed): for each scatterer (in order) and chirp j of
    the block, its tone at its exact path range R(t_j) (`position`) spread over w grid points with the
    exponential-of-semicircle kernel, times its antenna phases.

    kernel_poly (degree + 1, w): per tap, the kernel as a polynomial in u = s - 1/2, highest power first, s in
    [0, 1) the distance from the first grid point of the support to the tone's left edge (`cube._kernel_polynomials`).
    ant: the antenna phases as interleaved (re, im) float32, ant_j: j times them, (-im, re): a grid row's
    update is then 2K contiguous floats, kre ant + kim ant_j (indexed by row and column: a flat index would be
    checked for wrap-around on every element). First, per scatterer, three loops over the chirps, each vectorised
    (no libm call, no branch: `sincos`, the kernel's polynomials tap by tap), for all scatterers (scratch of 40
    bytes per scatterer and chirp: 1 MB for the benchmark car's block; chunks of 256 scatterers cost 5-10 %);
    then the grid updates, the scatterer's antenna phases in local arrays (held apart from `ext`, the update loop checks
    aliasing once per row instead of reloading them: 1.6x faster together with the contiguous argument types,
    the same bits). Every grid cell still sums its scatterers in order."""
    n, width = len(x), ant.shape[1]
    n_coef, w = kernel_poly.shape
    cre, cim = np.empty((n, bc), np.float32), np.empty((n, bc), np.float32)
    base = np.empty((n, bc), np.int64)
    psi = np.empty((n, w, bc), np.float32)
    u = np.empty(bc, np.float32)
    path = np.empty(bc)
    for i in range(n):
        if rho[i] == 0.0:  # a body point: its rotation terms add zeros (the same ranges, without the sines)
            for j in range(bc):
                t = times[j]
                px, py, dz = x[i] + vx[i] * t, y[i] + vy[i] * t, z[i] - sensor_z
                path[j] = np.sqrt(px * px + py * py + dz * dz) * path_factor[i]
        else:
            for j in range(bc):
                t = times[j]
                sin_w, cos_w = sincos(phi0[i] - omega[i] * t)
                px, py, pz = position(x[i], y[i], z[i], vx[i], vy[i], ux[i], uy[i], rho[i], cos_w, sin_w, t)
                dz = pz - sensor_z
                path[j] = np.sqrt(px * px + py * py + dz * dz) * path_factor[i]
        for j in range(bc):
            r = path[j]
            nu = beat * r
            frac = nu - np.floor(nu)  # aliasing: the complex sampling wraps beat frequencies beyond fs
            # amplitude and slow-time phase, plus the shift to the centred n'
            sin_p, cos_p = sincos(r * phase_per_m + phase0[i] + (2 * np.pi * half_ns) * frac)
            cre[i, j], cim[i, j] = np.float32(cos_p) * amp[i], np.float32(sin_p) * amp[i]
            xg = frac * grid  # tone position in grid points, [0, L)
            first = np.ceil(xg - 0.5 * w)  # first grid point of the kernel support
            u[j] = np.float32(first - xg + 0.5 * w - 0.5)
            base[i, j] = (np.int64(first) + w) * bc + j
        for tap in range(w):  # Horner, chirps innermost (a loop over the coefficients inside would not vectorise)
            row = psi[i, tap]
            c0 = kernel_poly[0, tap]
            for j in range(bc):
                row[j] = c0
            for d in range(1, n_coef):
                cd = kernel_poly[d, tap]
                for j in range(bc):
                    row[j] = row[j] * u[j] + cd
    a_re, a_j = np.empty(width, np.float32), np.empty(width, np.float32)
    for i in range(n):
        for k in range(width):
            a_re[k], a_j[k] = ant[i, k], ant_j[i, k]
        # tap by tap, the chirps' rows of the grid are neighbours (one stream through the grid, not w)
        for tap in range(w):
            for j in range(bc):
                kre, kim = psi[i, tap, j] * cre[i, j], psi[i, tap, j] * cim[i, j]
                row = ext[base[i, j] + tap * bc]
                # a literal trip count (RDL's 16 antennas, SRR's 8) lets LLVM unroll the row into whole vectors
                # without a remainder loop: 0.9 against 1.1 ms of the benchmark car's block, the same bits
                if width == 32:
                    for k in range(32):
                        row[k] += kre * a_re[k] + kim * a_j[k]
                elif width == 16:
                    for k in range(16):
                        row[k] += kre * a_re[k] + kim * a_j[k]
                else:
                    for k in range(width):
                        row[k] += kre * a_re[k] + kim * a_j[k]


@kernel(F4_3D_C, F4_3D_C, F4_1D_C, I8, F4_2D)
def add_block_signal(buf, f, deconv, grid, weights):
    """buf += the block's signal, f's rows deconvolved (n' = n - ns/2: rows L - ns/2 .. L - 1, then
    0 .. ns - ns/2 - 1 of the grid's sums), then times the range-Doppler window `weights` (ns, B) unless it
    has no columns; complex64 as float32 pairs, in one pass (three numpy passes before, the same roundings)."""
    ns, bc, width = buf.shape
    half = ns // 2
    windowed = weights.shape[1] > 0
    for n in range(ns):
        row = grid - half + n if n < half else n - half
        d = deconv[n]
        for j in range(bc):
            wt = weights[n, j] if windowed else np.float32(1.0)
            for q in range(width):
                v = buf[n, j, q] + f[row, j, q] * d
                buf[n, j, q] = v * wt if windowed else v


@helper
def _gamma_constants(shape):
    """(b, c) of numpy's Marsaglia-Tsang standard gamma sampler for `shape` > 1: shape - 1/3, 1 / sqrt(9 b)."""
    b = shape - 1.0 / 3.0
    return b, 1.0 / np.sqrt(9.0 * b)


@helper
def noncentral_chisquare(rng, df, nonc, b, c):
    """rng.noncentral_chisquare(df, nonc), the same value from the same draws, at twice the speed in a loop:
    numpy's algorithm for df > 3 and nonc > 0 (a chi-square of df - 1 degrees, twice a Marsaglia-Tsang gamma,
    plus a squared shifted normal) with the gamma's constants (b, c) = `_gamma_constants((df - 1) / 2)` hoisted out
    of the loop; any other case is numba's own call."""
    if not (df > 3.0 and nonc > 0.0):
        return rng.noncentral_chisquare(df, nonc)
    while True:
        while True:
            x = rng.standard_normal()
            v = 1.0 + c * x
            if v > 0.0:
                break
        v = v * v * v
        u = rng.random()
        if u < 1.0 - 0.0331 * (x * x) * (x * x):
            break
        if np.log(u) < 0.5 * x * x + b * (1.0 - v + np.log(v)):
            break
    n = rng.standard_normal() + np.sqrt(nonc)
    return 2.0 * (b * v) + n * n


@kernel(I8)
def _outputs(total):
    """The detection arrays of `dense_detections` / `peak_detections`: range, azimuth, Doppler, SNR, power
    (uninitialised), object_id, part, wheel_index (those of a false alarm)."""
    return (np.empty(total), np.empty(total), np.empty(total), np.empty(total), np.empty(total),
            np.full(total, -1, np.int32), np.full(total, 3, np.int8), np.full(total, -1, np.int8))  # 3: Part.CLUTTER


@kernel(GENERATOR, I8_1D, F8_1D, I8_1D, F8_1D, I4_1D, I1_1D, I1_1D, I8, I8, F8, I8, I8, I8, F8, F8, F8, F8, F8, F8,
        F8, F8, F8_1D_C)
def dense_detections(rng, occ, power, best, az, object_id, part, wheel_index, n_r, n_d, side_lobe, guard, outer,
                     n_virtual, threshold, dr, dv, vmax, beamwidth, azimuth_floor, fov_half, fa_mean, buf):
    """The dense model's decisions and measurements, drawing from `rng` in the order of the former numpy
    version: the main-lobe smear of the cells (`smear_cells`), the CA-CFAR decision of every smeared cell
    (the antenna-mean power from the non-central chi-square of L antennas' signal plus unit noise, against `threshold`
    times the noise estimate, unit noise plus the training ring's mean, `ring_mean`), the azimuth noise of
    the detections, then the false alarms (Poisson with mean `fa_mean`; SNR `threshold` plus the excess of a
    mean of n_virtual exponentials; uniform over the cells and the field of view).

    occ, power, best: the occupied cells ascending, their coherent power, their strongest scatterer; az and
    the labels per scatterer. Returns per detection, hits first: range, azimuth, Doppler, reported SNR
    (over the noise estimate) and cell power (over the thermal noise, linear), object_id, part, wheel_index."""
    cells, rows, cols, smeared, src = smear_cells(occ, power, best, n_r, n_d, side_lobe)
    ring = _ring(rows, cols, smeared, n_d, guard, outer, buf)
    g = np.sqrt(n_virtual)
    dof = 2 * n_virtual
    b, c = _gamma_constants((dof - 1) / 2.0)
    n = len(cells)
    hit = np.empty(n, np.bool_)
    snr_rep = np.empty(n)
    for k in range(n):
        measured = noncentral_chisquare(rng, float(dof), dof * smeared[k] / g, b, c) / dof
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
            s = src[k]
            rng_m[i] = rows[k] * dr
            sigma = np.hypot(beamwidth / (1.6 * np.sqrt(2.0 * max(smeared[k], 1.0))), azimuth_floor)
            az_m[i] = az[s] + az_noise[i] * sigma
            dop[i] = cols[k] * dv - vmax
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


@kernel(F8_2D_C, I8, I8, F8_1D_C)
def _padded_integral(p, hr, hd, buf):
    """The integral image of `p` padded by hr zero rows above and below (range) and hd circular columns on
    each side (Doppler), plus the leading zero row and column: ((n_r + 2 hr + 1) x (n_d + 2 hd + 1), a view of
    `buf`)."""
    n_r, n_d = p.shape
    rows, cols = n_r + 2 * hr + 1, n_d + 2 * hd + 1
    sat = buf[:rows * cols].reshape((rows, cols))
    sat[:] = 0.0
    for i in range(n_r):
        row = sat[1 + hr + i]
        row[1 + hd:1 + hd + n_d] = p[i]
        for j in range(hd):  # the circular margins
            row[1 + j] = p[i, (j - hd) % n_d]
            row[1 + hd + n_d + j] = p[i, j % n_d]
    _integral_image(sat)
    return sat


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
    sat = _padded_integral(p, hr, hd, buf)
    out = np.empty((sizes.shape[0], n_r, n_d))
    for q in range(sizes.shape[0]):
        a, b = sizes[q, 0] // 2, sizes[q, 1] // 2
        for i in range(n_r):
            r0, r1 = hr - a + i, hr + a + 1 + i
            for j in range(n_d):
                c0, c1 = hd - b + j, hd + b + 1 + j
                out[q, i, j] = sat[r1, c1] - sat[r0, c1] - sat[r1, c0] + sat[r0, c0]
    return out


@kernel(F8_2D_C, I8, I8, I8, I8, F8_1D, F8_1D, F8_1D_C, vectorised=True)  # (counts >= 1: `cfar._check_common`)
def ca_cfar(p, outer_r, outer_d, inner_r, inner_d, counts, alpha, buf):
    """CA-CFAR on the map p (`cfar.ca_cfar_2d`): the training ring's sum (outer box minus inner box, half-sizes
    per axis; zero beyond the range axis, circular in Doppler) per cell, the noise estimate max(ring, 0) /
    counts[row], the threshold alpha[row] times it, and the decision p > threshold, in one pass over the
    integral image: (mask, noise, threshold), the same values as the box sums and the numpy steps after them."""
    n_r, n_d = p.shape
    sat = _padded_integral(p, outer_r, outer_d, buf)
    mask = np.empty((n_r, n_d), np.bool_)
    noise = np.empty((n_r, n_d))
    threshold = np.empty((n_r, n_d))
    for i in range(n_r):
        r0, r1 = i, 2 * outer_r + 1 + i
        q0, q1 = outer_r - inner_r + i, outer_r + inner_r + 1 + i
        for j in range(n_d):
            c0, c1 = j, 2 * outer_d + 1 + j
            d0, d1 = outer_d - inner_d + j, outer_d + inner_d + 1 + j
            ring = (sat[r1, c1] - sat[r0, c1] - sat[r1, c0] + sat[r0, c0]) \
                - (sat[q1, d1] - sat[q0, d1] - sat[q1, d0] + sat[q0, d0])
            noise[i, j] = max(ring, 0.0) / counts[i]
            threshold[i, j] = alpha[i] * noise[i, j]
            mask[i, j] = p[i, j] > threshold[i, j]
    return mask, noise, threshold


@kernel(F8_1D, F8_1D, F8_1D, F8_1D, F8_1D, I8, I8, F8, F8, F8, I4_1D_C, U1_1D_C)
def point_cells(r, v, amp, e_re, e_im, n_r, n_d, dr, dv, vmax, slots, touched):
    """Coherent sum per range-Doppler cell (the cell each scatterer's mid-CPI range and aliased radial velocity
    fall in; FFT bin i covers [i, i + 1) cells): (cells ascending, field real, field imag, index of the
    strongest scatterer per cell, ties to the first). Slots and touched as in `_accumulate`."""
    n = len(r)
    cell = np.empty(n, np.int64)
    for j in range(n):
        cell[j] = min(int(np.floor(r[j] / dr)), n_r - 1) * n_d + _mod(int(np.floor((v[j] + vmax) / dv)), n_d)
    return _accumulate(cell, amp * e_re, amp * e_im, amp, np.arange(n), slots, touched)


@kernel(I8_1D, F8_1D, I8, I8, F8, I4_1D_C)
def smeared_peaks(occ, power, n_r, n_d, side_lobe, slots):
    """At the occupied cells (ascending) of a sparse power map: the main-lobe-smeared power and whether it is
    a positive maximum of the smeared map over the 3x3 neighbourhood (range neighbours clipped at the map's
    edges, Doppler ones wrapping; ties count as maxima), as the dense maps'
    `convolve1d` / `maximum_filter(mode=("nearest", "wrap"))` give: the smear along range (zero beyond the
    map) then along Doppler (wrapping), x * 1 + (x[-1] + x[+1]) * side_lobe per axis. Slots as in
    `_accumulate`; the loops call no helper that takes arrays (a call per lookup costs more than it)."""
    n = len(occ)
    held = np.zeros(n + 1)  # by slot, 0 for an empty cell
    held[1:] = power
    for k in range(n):
        slots[occ[k]] = k + 1
    is_peak = np.zeros(n, np.bool_)
    here = np.empty(n)
    q = np.empty(5)
    # per neighbour row (the cell's own first; rows past the edges are the edge row, the "nearest" mode), the
    # range smear at the five columns around the cell, then the Doppler smear at the three middle ones: the
    # same operations per smeared value as smearing each of the nine neighbours alone, in 45 lookups, not 81
    # (the maximum does not depend on the neighbours' order)
    for k in range(n):
        row = occ[k] // n_d
        col = occ[k] - row * n_d
        top = 0.0
        for dr in range(3):
            rr = min(max(row + (0, -1, 1)[dr], 0), n_r - 1)
            for j in range(5):
                c = _mod(col + j - 2, n_d)
                below = held[slots[(rr - 1) * n_d + c]] if rr > 0 else 0.0
                above = held[slots[(rr + 1) * n_d + c]] if rr < n_r - 1 else 0.0
                q[j] = held[slots[rr * n_d + c]] * 1.0 + (below + above) * side_lobe
            for j in range(1, 4):
                value = q[j] * 1.0 + (q[j - 1] + q[j + 1]) * side_lobe
                if dr == 0 and j == 2:
                    here[k] = value
                top = max(top, value)
        is_peak[k] = here[k] == top and here[k] > 0
    for k in range(n):
        slots[occ[k]] = 0
    return here, is_peak


@kernel(GENERATOR, I8_1D, F8_1D, I8_1D, F8_1D, F8_1D, F8_1D, I4_1D, I1_1D, I1_1D, I8, I8, F8, I8, I8, I8, F8, F8, F8,
        F8, F8, F8, F8, F8, I4_1D_C, F8_1D_C)
def peak_detections(rng, occ, power, best, r, v, az, object_id, part, wheel_index, n_r, n_d, side_lobe, guard, outer,
                    n_virtual, threshold, dr, dv, vmax, beamwidth, azimuth_floor, fov_half, fa_mean, slots, buf):
    """The peak model's decisions and measurements (`detection.detect`, peaks="local-max"), drawing from `rng`
    in the order of the former numpy version: candidates are the occupied cells that are 3x3 maxima of the
    smeared map (range neighbours clipped at the edges, Doppler ones wrapping); the CA-CFAR decision on the
    ring mean of the unsmeared map times the smear's gain; then range, Doppler and azimuth noise
    (Cramér-Rao form plus the azimuth floor) and the false alarms (uniform within their cells).

    occ, power, best: the occupied cells ascending, their coherent power, their strongest scatterer; r, v, az
    and the labels per scatterer. Returns what `dense_detections` returns."""
    n = len(occ)
    snr, is_peak = smeared_peaks(occ, power, n_r, n_d, side_lobe, slots)
    ring_all = ring_mean(occ, power, n_r, n_d, guard, outer, buf)
    g = np.sqrt(n_virtual)
    dof = 2 * n_virtual
    b, c = _gamma_constants((dof - 1) / 2.0)
    gain = (1.0 + 2.0 * side_lobe) ** 2  # the smear keeps the ring's total power times this
    hit = np.zeros(n, np.bool_)
    snr_rep = np.empty(n)
    for k in range(n):
        if is_peak[k]:
            measured = noncentral_chisquare(rng, float(dof), dof * snr[k] / g, b, c) / dof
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


@kernel(F8_1D_RO, F8_1D_RO, F8_1D_RO, F8)
def received_amplitude(rcs_amplitude, path_range, azimuth, factor):
    """The radar equation (`cube.LinkBudget.amplitude`): rcs_amplitude max(cos az, 0) factor / max(R, 0.1)^2 per
    element."""
    out = np.empty(len(rcs_amplitude))
    for i in range(len(out)):
        m = max(path_range[i], 0.1)
        out[i] = rcs_amplitude[i] * max(np.cos(azimuth[i]), 0.0) * factor / (m * m)
    return out


@kernel(F8_1D_RO, F8_1D_RO, F8, F8)
def unit_snr(range_m, azimuth, factor, gain):
    """`cube.LinkBudget.unit_snr`: the SNR of 1 m^2 after a coherent `gain`, at least 1e-30."""
    if len(range_m) != len(azimuth):
        raise ValueError("unit_snr: range_m and azimuth must have one length")
    unit = received_amplitude(np.ones(len(range_m)), range_m, azimuth, factor)
    for i in range(len(unit)):
        unit[i] = max(unit[i] * unit[i] * gain, 1e-30)
    return unit


@kernel(F8_1D_RO, F8_1D_RO, F8_1D_RO, F8, F8)
def rcs_estimate(snr_db, range_m, azimuth, factor, gain):
    """`detection.rcs_estimate`: 10 log10(SNR / unit_snr) at the measured range and azimuth, the SNR at least
    1e-12. The three arrays have one length."""
    if not len(snr_db) == len(range_m) == len(azimuth):
        raise ValueError("rcs_estimate: snr_db, range_m and azimuth must have one length")
    unit = unit_snr(range_m, azimuth, factor, gain)
    out = np.empty(len(unit))
    for i in range(len(out)):
        out[i] = 10.0 * np.log10(max(10.0 ** (snr_db[i] / 10.0), 1e-12) / unit[i])
    return out


#: `detection_frame`'s arguments after the scatterers, time and sensor height: the sensor's and the model's
#: constants (`detection._frame_constants`), then dense, max_detections and the scratch
_FRAME_TAIL = (F8, F8, F8, I8, I8, F8, F8, F8, F8, F8, F8, F8, I8, F8, F8, F8, I8, I8, I8, I8,
               I4_1D_C, U1_1D_C, F8_1D_C)


@kernel(GENERATOR, F8_2D_C, I4_1D, I1_1D, I1_1D, F8_1D, F8, F8, *_FRAME_TAIL)
def detection_frame(rng, floats, object_id, part, wheel_index, path_factor, t0, sensor_z, cpi, amplitude_factor,
                    map_gain, n_r, n_d, dr, dv, vmax, max_range, fov_half, beamwidth, azimuth_floor, n_virtual,
                    threshold, fa_mean, side_lobe, guard, outer, dense, max_detections, slots, touched, buf):
    """One sensor's frame of the detection model (`detection.detect`), in one call: the scatterers' kinematics
    and radar equation, those in view, the coherent cell sums (dense: swept over the Doppler cells of the CPI's
    central half), the decisions and measurements (`dense_detections` or `peak_detections`, drawing from
    `rng`), then dB, the RCS estimate and, if max_detections > 0, the strongest that many by cell power (ties
    to the first, original order kept). amplitude_factor: the radar equation's 1 m^2 at 1 m (`cube.
    amplitude_factor`); map_gain: the power map's amplitude gain (`detection._amplitude_gain`).
    Returns per detection: range, azimuth, Doppler, RCS (dBsm), SNR (dB), cell power (dB), object_id, part,
    wheel_index. The scatterers as the kernels' set (`perception.scene.Scatterers.as_set`)."""
    times = np.array([t0 + 0.5 * cpi, t0 + 0.25 * cpi, t0 + 0.75 * cpi]) if dense else np.array([t0 + 0.5 * cpi])
    f = floats
    ranges, px, py, vr_all = kinematics(f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8], f[9], path_factor, times,
                                        sensor_z)
    r_mid = ranges[:, 0]  # (strided views: the kernels below take any layout)
    az_all = np.arctan2(py, px)
    amp = received_amplitude(f[10], r_mid, az_all, amplitude_factor)
    for i in range(len(amp)):
        amp[i] *= map_gain
    r, v, az, a, e_re, e_im, vr, oid, prt, whl = visible(r_mid, vr_all, az_all, amp, f[11], object_id, part,
                                                         wheel_index, max_range, fov_half, vmax)
    if dense:
        occ, f_re, f_im, best = sweep_cells(r, v, vr[:, 1], vr[:, 2], a, e_re, e_im, n_r, n_d, dr, dv,
                                            vmax, slots, touched)
    else:
        occ, f_re, f_im, best = point_cells(r, v, a, e_re, e_im, n_r, n_d, dr, dv, vmax, slots, touched)
    power = np.empty(len(occ))
    for k in range(len(occ)):
        power[k] = np.hypot(f_re[k], f_im[k]) ** 2  # (numpy's |z|^2, to its rounding)
    if dense:
        rng_m, az_m, dop, snr_lin, power_lin, d_oid, d_prt, d_whl = dense_detections(
            rng, occ, power, best, az, oid, prt, whl, n_r, n_d, side_lobe, guard, outer, n_virtual, threshold, dr, dv,
            vmax, beamwidth, azimuth_floor, fov_half, fa_mean, buf)
    else:
        rng_m, az_m, dop, snr_lin, power_lin, d_oid, d_prt, d_whl = peak_detections(
            rng, occ, power, best, r, v, az, oid, prt, whl, n_r, n_d, side_lobe, guard, outer, n_virtual, threshold,
            dr, dv, vmax, beamwidth, azimuth_floor, fov_half, fa_mean, slots, buf)
    n = len(rng_m)
    snr_db, power_db = np.empty(n), np.empty(n)
    for i in range(n):
        snr_db[i] = 10.0 * np.log10(max(snr_lin[i], 1e-12))
        power_db[i] = 10.0 * np.log10(max(power_lin[i], 1e-12))
    if 0 < max_detections < n:  # a series radar's output list
        keep = np.sort(np.argsort(-power_db, kind="mergesort")[:max_detections])
        rng_m, az_m, dop, snr_db, power_db = rng_m[keep], az_m[keep], dop[keep], snr_db[keep], power_db[keep]
        d_oid, d_prt, d_whl = d_oid[keep], d_prt[keep], d_whl[keep]
    rcs = rcs_estimate(snr_db, rng_m, az_m, amplitude_factor, float(n_r * n_d))
    return rng_m, az_m, dop, rcs, snr_db, power_db, d_oid, d_prt, d_whl


@kernel(GENERATOR, F8_2D_C, I4_1D, I1_1D, I1_1D, F8_1D, F8, F8, *_FRAME_TAIL, F8, F8, F8, F8, I8)
def detection_points(rng, floats, object_id, part, wheel_index, path_factor, t0, sensor_z, cpi, amplitude_factor,
                     map_gain, n_r, n_d, dr, dv, vmax, max_range, fov_half, beamwidth, azimuth_floor, n_virtual,
                     threshold, fa_mean, side_lobe, guard, outer, dense, max_detections, slots, touched, buf, mount_x,
                     mount_y, cos_yaw, sin_yaw, sensor):
    """`detection_frame` as PointCloud records in the set-up's frame (`fused_points`): the simulator's frame of
    one mount in one call."""
    rng_m, az_m, dop, rcs, snr_db, _, oid, prt, whl = detection_frame(
        rng, floats, object_id, part, wheel_index, path_factor, t0, sensor_z, cpi, amplitude_factor, map_gain, n_r,
        n_d, dr, dv, vmax, max_range, fov_half, beamwidth, azimuth_floor, n_virtual, threshold, fa_mean, side_lobe,
        guard, outer, dense, max_detections, slots, touched, buf)
    return fused_points(rng_m, az_m, dop, rcs, snr_db, oid, prt, whl, mount_x, mount_y, cos_yaw, sin_yaw, sensor)
