"""The network's first layers on the sparse BEV image: computed only where the image is not empty.

A radar BEV image is ~0.3 % non-zero (one car at 8 m: 475 of 173,056 pixels after DIL-3), yet the stem and
the first three CSP stages, run densely, cost ~9 ms of a ~20 ms batch-1 frame on one CPU thread. Every layer
there is local (3x3 or 1x1 convolutions, residual sums, channel concatenations), so a pixel whose receptive
field holds only empty input has the value it has for an all-empty image: its *background*, computed once
per layer and image size by the dense layers themselves. `SparseEarlyStages` computes the layers only at
the *active* pixels (those whose receptive field reaches a non-empty input pixel), reading the background
elsewhere, and hands the next stage the dense channels_last map: background plus the active values.

Per stage, one active set serves every layer at its resolution: the down-sampling convolution's reach grown
by one pixel per residual block (each adds a 3x3 convolution), the largest set any of the stage's layers
needs; a layer computed at a pixel outside its own reach gives that pixel's background, so the set only has to
be large enough. A layer is one matrix product of the active pixels' patches (BLAS, float32): the values
equal the dense layers' to float32 rounding (oneDNN sums in another order), bit for bit from run to run
for the same BLAS thread count (as the dense layers' for the same torch thread count).
`ComplexYOLO.inference_layout`'s forward runs the stem and stages 1-3 so without gradients (stage 4's
26 x 26 map is mostly active); dense images (a set over a quarter of the map at any stage), autocast and
activations other than leaky ReLU run the dense layers.
"""

from __future__ import annotations

import threading

import numpy as np
import torch
from numba import types

from perception.bev import occupied_pixels
from perception.complexyolo.layers import Residual
from perception.jit import F8, I8, I8_1D, kernel

_F4_2D_C, _F4_3D_C, _F4_4D_C = types.float32[:, ::1], types.float32[:, :, ::1], types.float32[:, :, :, ::1]
_I4_2D_C, _U1_2D_C = types.int32[:, ::1], types.uint8[:, ::1]

#: above this share of active pixels at any resolution the dense layers are faster (checked before its layers run)
DENSE_SHARE = 0.25


@kernel(I8_1D, I8_1D, I8, I8, I8, I8, I8, I8, _U1_2D_C)
def reach(rows, cols, k, stride, pad, grow, h_out, w_out, mark):
    """The output pixels (row-major) of a k x k convolution (stride, zero padding pad) whose window holds one
    of the input pixels (rows, cols), grown by `grow` pixels each way (Chebyshev), within h_out x w_out.
    mark: (h_out, w_out) uint8 scratch, zero on entry and on return."""
    n = len(rows)
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    r0, r1, c0, c1 = h_out, -1, w_out, -1
    for p in range(n):
        # o stride - pad <= r <= o stride - pad + k - 1
        lo_r = max(-((k - 1 - rows[p] - pad) // stride) - grow, 0)
        hi_r = min((rows[p] + pad) // stride + grow, h_out - 1)
        lo_c = max(-((k - 1 - cols[p] - pad) // stride) - grow, 0)
        hi_c = min((cols[p] + pad) // stride + grow, w_out - 1)
        for i in range(lo_r, hi_r + 1):
            for j in range(lo_c, hi_c + 1):
                mark[i, j] = 1
        r0, r1, c0, c1 = min(r0, lo_r), max(r1, hi_r), min(c0, lo_c), max(c1, hi_c)
    m = 0
    for i in range(r0, r1 + 1):
        for j in range(c0, c1 + 1):
            m += mark[i, j]
    out_r, out_c = np.empty(m, np.int64), np.empty(m, np.int64)
    q = 0
    for i in range(r0, r1 + 1):
        for j in range(c0, c1 + 1):
            if mark[i, j]:
                out_r[q], out_c[q] = i, j
                mark[i, j] = 0
                q += 1
    return out_r, out_c


@kernel(_F4_2D_C, _F4_3D_C, _I4_2D_C, I8_1D, I8_1D, _F4_4D_C, types.float32[::1], I8, I8, F8)
def conv_points(values, background, slot, rows, cols, weight, bias, stride, pad, slope):
    """A convolution plus leaky ReLU at the output pixels (rows, cols): (n, C_out) float32.

    The input map is `background` (C_in, H, W) but at the pixels where slot[i, j] > 0, whose channels are
    values[slot - 1]; zero padding beyond the map. weight: (k, k, C_in, C_out), bias (C_out,). The pixels'
    k x k x C_in patches are gathered into one matrix and multiplied by the weights' in one BLAS sgemm
    (float32, as the dense layers): 1.6-2.2x the speed of a loop that accumulates per pixel."""
    k, c_in, c_out = weight.shape[0], weight.shape[2], weight.shape[3]
    h, w = background.shape[1], background.shape[2]
    n = len(rows)
    patches = np.zeros((n, k * k * c_in), np.float32)
    for p in range(n):
        for dy in range(k):
            iy = rows[p] * stride + dy - pad
            if iy < 0 or iy >= h:
                continue
            for dx in range(k):
                ix = cols[p] * stride + dx - pad
                if ix < 0 or ix >= w:
                    continue
                s, o = slot[iy, ix], (dy * k + dx) * c_in
                if s > 0:
                    for ci in range(c_in):
                        patches[p, o + ci] = values[s - 1, ci]
                else:
                    for ci in range(c_in):
                        patches[p, o + ci] = background[ci, iy, ix]
    out = np.dot(patches, weight.reshape(k * k * c_in, c_out))
    slope32 = np.float32(slope)
    for p in range(n):
        for co in range(c_out):
            y = out[p, co] + bias[co]
            out[p, co] = y if y > 0 else y * slope32
    return out


def _dense(rows: np.ndarray, shape: tuple[int, int]) -> bool:
    """Whether an active set of len(rows) pixels of a `shape` map is better served by the dense layers."""
    return len(rows) > DENSE_SHARE * shape[0] * shape[1]


class _Level:
    """The active pixels of one resolution and their slot map (row-major slot + 1 per active pixel, 0 elsewhere),
    borrowed from the thread's scratch and cleared by `release`."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int], slot: np.ndarray) -> None:
        self.rows, self.cols, self.shape, self.slot = rows, cols, shape, slot
        slot[rows, cols] = np.arange(1, len(rows) + 1, dtype=np.int32)

    def release(self) -> None:
        self.slot[self.rows, self.cols] = 0


class _Map:
    """A feature map: its background (C, H, W) and its values (n, C) at its level's active pixels."""

    def __init__(self, values: np.ndarray, background: np.ndarray, level: _Level) -> None:
        self.values, self.background, self.level = values, background, level


class SparseEarlyStages:
    """The stem and the first `n_stages` CSP stages of a BatchNorm-folded `ComplexYOLO` (leaky ReLU), evaluated at
    the active pixels only (module docstring). Call with a (B, 3, H, W) float32 batch: the last stage's output
    as a channels_last (B, C, H / 2^n, W / 2^n) tensor, or None where the dense layers should run instead."""

    def __init__(self, model: torch.nn.Module, n_stages: int = 2) -> None:
        if model.config.activation != "leaky":
            raise ValueError(f"SparseEarlyStages needs leaky ReLU activations, got {model.config.activation!r}")
        if not getattr(model, "batchnorm_folded", False):
            raise ValueError("SparseEarlyStages needs a BatchNorm-folded model (ComplexYOLO.fuse_batchnorm)")
        self.model = model
        self.names = ["stem"] + [f"stage{i}" for i in range(1, n_stages + 1)]
        # the modules holding the layers' parameters, and their names there (walking the modules each call: 0.15 ms)
        self._owners = [(mod, key) for name in self.names for mod in getattr(model, name).modules()
                        for key, p in mod._parameters.items() if p is not None]
        self._cache: dict[tuple, np.ndarray] = {}
        self._version: tuple = ()
        self._scratch = threading.local()

    def __getstate__(self) -> dict:  # (copies and pickles start with empty caches and their own scratch)
        return {"model": self.model, "names": self.names, "_owners": self._owners}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._cache, self._version, self._scratch = {}, (), threading.local()

    # --- caches: weights and backgrounds, rebuilt when a parameter changes (load_state_dict bumps _version; with
    # assign=True it brings new Parameter objects, hence the modules' current ones, by identity). A change that
    # bypasses the version counter (through `.data`, or in place on an inference tensor) needs `clear()`
    def clear(self) -> None:
        """Forget the cached weights and backgrounds (they are rebuilt on the next call)."""
        self._cache.clear()
        self._version = ()

    def _check_version(self) -> None:
        # (an inference tensor has no version counter: a model built under inference_mode is keyed by storage)
        version = tuple((id(p), -1 if p.is_inference() else p._version, p.data_ptr())
                        for p in (owner._parameters[key] for owner, key in self._owners))
        if version != self._version:
            self._cache.clear()
            self._version = version

    def _plan(self, name: str, layer: torch.nn.Module) -> tuple:
        """(weight (k, k, C_in, C_out), bias, stride, padding, leaky slope) of a folded Conv layer."""
        key = ("plan", name)
        if key not in self._cache:
            conv, _, act = layer
            k, st, pad = conv.kernel_size, conv.stride, conv.padding
            if k[0] != k[1] or st[0] != st[1] or pad != (k[0] // 2, k[1] // 2):
                raise ValueError(f"{name}: square kernels, strides and same padding only")
            w = conv.weight.detach().float().permute(2, 3, 1, 0).contiguous().numpy()
            self._cache[key] = (w, conv.bias.detach().float().contiguous().numpy(), st[0], pad[0],
                                float(act.negative_slope))
        return self._cache[key]

    def _background(self, key: tuple, make) -> np.ndarray:
        if key not in self._cache:
            self._cache[key] = np.ascontiguousarray(make(), dtype=np.float32)
        return self._cache[key]

    def _buffer(self, kind: str, shape: tuple[int, int], dtype) -> np.ndarray:
        """The thread's zeroed scratch map of `shape` (left zeroed by its user)."""
        store = self._scratch.__dict__
        key = (kind, shape)
        if key not in store:
            store[key] = np.zeros(shape, dtype)
        return store[key]

    # --- layers
    def _conv(self, name: str, layer: torch.nn.Module, x: _Map, level: _Level, background: np.ndarray | None = None
              ) -> _Map:
        """`layer` (Conv: folded convolution, identity, leaky ReLU) at `level`'s pixels; its background the dense
        layer's output for x's background unless given."""
        w, b, stride, pad, slope = self._plan(name, layer)
        bg_in = x.background
        bg = background if background is not None else self._background(
            ("bg", name, bg_in.shape), lambda: layer(torch.from_numpy(bg_in)[None])[0].numpy())
        values = conv_points(x.values, bg_in, x.level.slot, level.rows, level.cols, w, b, stride, pad, slope)
        return _Map(values, bg, level)

    def _stage(self, name: str, stage: torch.nn.Module, x: _Map) -> _Map | None:
        """The stage's output map, or None (x's level released) where its active set is dense."""
        down = stage.down[0]
        h, w = x.background.shape[1:]
        shape = ((h + 2 * down.padding[0] - down.kernel_size[0]) // down.stride[0] + 1,
                 (w + 2 * down.padding[1] - down.kernel_size[1]) // down.stride[1] + 1)
        n_res = sum(isinstance(b, Residual) for b in stage.blocks)
        rows, cols = reach(x.level.rows, x.level.cols, down.kernel_size[0], down.stride[0], down.padding[0], n_res,
                           shape[0], shape[1], self._buffer("mark", shape, np.uint8))
        if _dense(rows, shape):
            x.level.release()
            return None
        level = _Level(rows, cols, shape, self._buffer("slot", shape, np.int32))
        d = self._conv(f"{name}.down", stage.down, x, level)
        x.level.release()
        a = self._conv(f"{name}.split_a", stage.split_a, d, level)
        b = self._conv(f"{name}.split_b", stage.split_b, d, level)
        for i, block in enumerate(stage.blocks):
            key = f"{name}.blocks.{i}"
            if isinstance(block, Residual):
                hid = self._conv(f"{key}.body.0", block.body[0], b, level)
                hid = self._conv(f"{key}.body.1", block.body[1], hid, level)
                bg = self._background(("add", key, b.background.shape), lambda b=b, hid=hid: b.background + hid.background)
                b = _Map(b.values + hid.values, bg, level)
            else:
                b = self._conv(key, block, b, level)
        bg = self._background(("cat", name, b.background.shape),
                              lambda: np.concatenate([b.background, a.background]))
        cat = _Map(np.ascontiguousarray(np.concatenate([b.values, a.values], 1)), bg, level)
        return self._conv(f"{name}.merge", stage.merge, cat, level)

    def _image(self, image: np.ndarray) -> _Map | None:
        """The last stage's map of one (C, H, W) image, None where it is dense."""
        c, h, w = image.shape
        stem = self.model.stem
        r_in, c_in = occupied_pixels(image)
        if _dense(r_in, (h, w)):
            return None
        rows, cols = reach(r_in, c_in, stem[0].kernel_size[0], stem[0].stride[0], stem[0].padding[0], 0, h, w,
                           self._buffer("mark", (h, w), np.uint8))
        if _dense(rows, (h, w)):
            return None
        # the input read as a background without active pixels (a slot map that stays zero)
        source = _Map(np.zeros((0, c), np.float32), image, _Level(r_in[:0], c_in[:0], (h, w),
                                                                  self._buffer("zero", (h, w), np.int32)))
        empty = self._background(("bg", "stem", image.shape),
                                 lambda: stem(torch.zeros((1,) + image.shape))[0].numpy())
        x = self._conv("stem", stem, source, _Level(rows, cols, (h, w), self._buffer("slot", (h, w), np.int32)), empty)
        for name in self.names[1:]:
            x = self._stage(name, getattr(self.model, name), x)
            if x is None:
                return None
        x.level.release()
        return x

    def __call__(self, x: torch.Tensor) -> torch.Tensor | None:
        if (x.dtype != torch.float32 or x.dim() != 4 or x.shape[0] == 0 or x.shape[1] != self.model.stem[0].in_channels
                or torch.is_grad_enabled() or torch.is_autocast_enabled("cpu")):
            return None
        self._check_version()
        images = x.detach().numpy()
        maps = []
        try:
            for image in images:
                m = self._image(np.ascontiguousarray(image))
                if m is None:
                    return None
                maps.append(m)
        except BaseException:  # (an interrupted call must not leave slots behind for the next one)
            for buf in self._scratch.__dict__.values():
                buf[...] = 0
            raise
        bg = maps[0].background  # (C, H, W): the same for every image of the batch
        key = ("hwc", self.names[-1], bg.shape)
        bg_hwc = self._background(key, lambda: bg.transpose(1, 2, 0))
        out = np.empty((len(maps),) + bg_hwc.shape, np.float32)
        out[:] = bg_hwc
        for i, m in enumerate(maps):
            out[i, m.level.rows, m.level.cols] = m.values
        return torch.from_numpy(out).permute(0, 3, 1, 2)  # (B, C, H, W) in channels_last memory
