"""Kernels draw from the caller's np.random.Generator exactly as numpy would (perception/jit.py's unboxing
of the generator, whose pointers are kept per generator object)."""

import numpy as np

from perception.jit import GENERATOR, I8, kernel


@kernel(GENERATOR, I8)
def _normals(rng, n):
    out = np.empty(n)
    for i in range(n):
        out[i] = rng.standard_normal()
    return out


def test_kernel_draws_continue_the_generators_own_streams():
    a, b = np.random.default_rng(1), np.random.default_rng(2)
    ref_a, ref_b = np.random.default_rng(1), np.random.default_rng(2)
    # interleaved calls on two generators, and numpy draws between them: each stream goes on where it was
    for rng, ref in ((a, ref_a), (b, ref_b), (a, ref_a), (a, ref_a), (b, ref_b)):
        np.testing.assert_array_equal(_normals(rng, 5), ref.standard_normal(5))
        np.testing.assert_array_equal(rng.random(3), ref.random(3))


def test_a_new_generator_at_a_freed_ones_address_gets_its_own_state():
    # more generators than the pointer cache keeps (256): once it is cleared, freed bit generators' addresses
    # are reused by new ones, which must not get a stale entry's state
    for seed in range(300):
        rng = np.random.default_rng(seed)
        np.testing.assert_array_equal(_normals(rng, 2), np.random.default_rng(seed).standard_normal(2))
        del rng
