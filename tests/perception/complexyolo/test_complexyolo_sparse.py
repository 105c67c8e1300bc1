"""The sparse early layers (`perception.complexyolo.sparse`) against the dense layers they replace."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from perception.bev import BEVConfig, dilate, project
from perception.complexyolo import sparse
from perception.complexyolo.config import ModelConfig, preset
from perception.complexyolo.model import ComplexYOLO
from perception.complexyolo.sparse import SparseEarlyStages, reach
from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL


def _model(seed: int = 0, activation: str = "leaky") -> ComplexYOLO:
    torch.manual_seed(seed)
    m = ComplexYOLO(preset("small") if activation == "leaky" else
                    ModelConfig(**{**preset("small").__dict__, "activation": activation}))
    with torch.no_grad():
        for p in m.parameters():  # weights of a trained model's scale, biases that matter
            p.add_(0.1 * torch.randn_like(p))
        m(torch.randn(2, 3, 64, 64))  # BatchNorm statistics
    return m.eval().fuse_batchnorm().inference_layout()


def _dense_early(m: ComplexYOLO, x: torch.Tensor, n_stages: int = ComplexYOLO.SPARSE_STAGES) -> torch.Tensor:
    x = m.stem(x.contiguous())
    for i in range(1, n_stages + 1):
        x = getattr(m, f"stage{i}")(x.contiguous(memory_format=torch.channels_last) if i == 3 else x)
    return x


def _sparse_image(rng, shape, n, edges=False) -> np.ndarray:
    img = np.zeros(shape, np.float32)
    rows, cols = rng.integers(0, shape[1], n), rng.integers(0, shape[2], n)
    if edges:  # the corners and borders, where zero padding meets the background
        rows = np.concatenate([rows, [0, 0, shape[1] - 1, shape[1] - 1, 0, shape[1] // 2]])
        cols = np.concatenate([cols, [0, shape[2] - 1, 0, shape[2] - 1, shape[2] // 3, shape[2] - 1]])
    img[:, rows, cols] = rng.uniform(-1, 1, (shape[0], len(rows))).astype(np.float32)
    img[1, rows[::3], cols[::3]] = 0.0  # some pixels with a zero channel
    return img


@pytest.fixture(scope="module")
def radar_batch():
    sim = RadarSimulator(RDL, fidelity="detection", seed=3)
    pcs = [sim.scan([VehicleTarget(2.5 + 3 * i, 1.5 - i, math.pi - 0.4 * i, 20 / 3.6)]) for i in range(3)]
    imgs = [dilate(project(pc, config=BEVConfig()), 3) for pc in pcs]
    imgs.append(np.zeros_like(imgs[0]))  # an empty frame: the background alone
    return torch.from_numpy(np.stack(imgs))


def test_sparse_early_layers_equal_the_dense_ones_on_radar_frames(radar_batch):
    m = _model()
    with torch.inference_mode():
        want = _dense_early(m, radar_batch)
        got = m.sparse_early(radar_batch)
        assert got is not None and got.is_contiguous(memory_format=torch.channels_last)
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5 * float(want.abs().max()))
        assert torch.equal(got[3], want[3])  # the empty frame is the cached dense background itself
        sparse_heads = m(radar_batch)
        m.sparse_early = None
        dense_heads = m(radar_batch)
    for a, b in zip(sparse_heads, dense_heads):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("n_stages", [1, 2, 3])
def test_sparse_early_layers_at_the_image_edges_and_on_a_non_square_image(seed, n_stages):
    rng = np.random.default_rng(seed)
    m = _model(seed)
    x = torch.from_numpy(np.stack([_sparse_image(rng, (3, 320, 448), 4, edges=True) for _ in range(2)]))
    with torch.inference_mode():
        want = _dense_early(m, x, n_stages)
        got = SparseEarlyStages(m, n_stages)(x)
    scale = 2 ** n_stages
    assert got is not None and got.shape == want.shape == (2, 4 * scale, 320 // scale, 448 // scale)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5 * float(want.abs().max()))


def test_dense_images_autocast_and_gradients_run_the_dense_layers():
    m = _model()
    x = torch.randn(1, 3, 64, 64)  # every pixel non-zero
    with torch.inference_mode():
        assert m.sparse_early(x) is None
        torch.testing.assert_close(m(x)[0], ComplexYOLO.forward(_without_sparse(m), x)[0], rtol=0, atol=0)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            assert m.sparse_early(torch.zeros(1, 3, 64, 64)) is None
    assert m.sparse_early(torch.zeros(1, 3, 64, 64)) is None  # gradients enabled
    with torch.no_grad():
        assert m.sparse_early(torch.zeros(1, 3, 64, 64)) is not None


def _without_sparse(m: ComplexYOLO) -> ComplexYOLO:
    d = copy.deepcopy(m)
    d.sparse_early = None
    return d


def test_new_weights_rebuild_the_cached_backgrounds():
    m, other = _model(0), _model(1)
    rng = np.random.default_rng(5)
    x = torch.from_numpy(_sparse_image(rng, (3, 320, 448), 5)[None])
    with torch.no_grad():
        m.sparse_early(x)  # caches the backgrounds and weights of the first model
        m.load_state_dict(other.state_dict())
        want = _dense_early(m, x)
        got = m.sparse_early(x)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5 * float(want.abs().max()))


def test_an_interrupted_call_leaves_no_slots_behind(monkeypatch):
    m = _model()
    rng = np.random.default_rng(6)
    x = torch.from_numpy(_sparse_image(rng, (3, 320, 448), 5)[None])
    real, calls = sparse.conv_points, []

    def failing(*args):
        calls.append(1)
        if len(calls) == 4:  # inside stage 1, its level's slots filled
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(sparse, "conv_points", failing)
    with torch.no_grad(), pytest.raises(KeyboardInterrupt):
        m.sparse_early(x)
    monkeypatch.setattr(sparse, "conv_points", real)
    with torch.no_grad():
        torch.testing.assert_close(m.sparse_early(x), _dense_early(m, x), rtol=1e-5, atol=1e-4)


def test_other_activations_have_no_sparse_path():
    m = _model(activation="mish")
    assert m.sparse_early is None
    with pytest.raises(ValueError, match="leaky"):
        SparseEarlyStages(m)
    with pytest.raises(ValueError, match="folded"):
        SparseEarlyStages(ComplexYOLO(preset("small")).eval())


@pytest.mark.parametrize("k, stride, grow", [(3, 1, 0), (3, 2, 0), (3, 2, 2), (1, 1, 1), (3, 1, 3)])
def test_reach_is_the_set_of_windows_that_hold_an_input_pixel(k, stride, grow):
    rng = np.random.default_rng(k * 10 + stride + grow)
    h, w = 23, 37
    pad = k // 2
    ho, wo = (h + 2 * pad - k) // stride + 1, (w + 2 * pad - k) // stride + 1
    rows, cols = rng.integers(0, h, 9), rng.integers(0, w, 9)
    rows[0], cols[0], rows[1], cols[1] = 0, 0, h - 1, w - 1
    mark = np.zeros((ho, wo), np.uint8)
    got = set(zip(*reach(rows, cols, k, stride, pad, grow, ho, wo, mark)))
    assert not mark.any()
    inputs = set(zip(rows.tolist(), cols.tolist()))
    hit = {(i, j) for i in range(ho) for j in range(wo)
           if any((i * stride - pad + a, j * stride - pad + b) in inputs for a in range(k) for b in range(k))}
    want = {(i, j) for i in range(ho) for j in range(wo)
            if any(abs(i - p) <= grow and abs(j - q) <= grow for p, q in hit)}
    assert got == want


def test_a_copied_model_runs_its_own_layers():
    m = _model(0)
    rng = np.random.default_rng(7)
    x = torch.from_numpy(_sparse_image(rng, (3, 320, 448), 5)[None])
    with torch.no_grad():
        before = m.sparse_early(x)
        c = copy.deepcopy(m)
        assert c.sparse_early.model is c
        c.load_state_dict(_model(2).state_dict())
        torch.testing.assert_close(c.sparse_early(x), _dense_early(c, x), rtol=1e-5, atol=1e-4)
        assert torch.equal(m.sparse_early(x), before)


def test_an_empty_batch_runs_the_dense_layers():
    m = _model()
    with torch.inference_mode():
        assert m.sparse_early(torch.zeros(0, 3, 64, 64)) is None
        assert [h.shape[0] for h in m(torch.zeros(0, 3, 64, 64))] == [0, 0, 0]


def test_new_parameter_objects_and_cleared_caches_rebuild_the_backgrounds():
    m = _model(0)
    x = torch.from_numpy(_sparse_image(np.random.default_rng(8), (3, 320, 448), 5)[None])
    with torch.no_grad():
        m.sparse_early(x)
        m.load_state_dict(_model(3).state_dict(), assign=True)  # new Parameter objects
        torch.testing.assert_close(m.sparse_early(x), _dense_early(m, x), rtol=1e-5, atol=1e-4)
        m.stem[0].bias.data.add_(0.5)  # (bypasses the version counter: clear() is the way)
        m.sparse_early.clear()
        torch.testing.assert_close(m.sparse_early(x), _dense_early(m, x), rtol=1e-5, atol=1e-4)
