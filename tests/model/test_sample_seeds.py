"""TraceGen.sample with one seed per observation (what the server's dynamic batching relies on): row i
draws the noise a batch of one with seed[i] draws; a wrong number of seeds is refused."""

import pytest
import torch

from tracegen.errors import InputError


def rows(batch, i):
    return {k: v[i : i + 1] for k, v in batch.items()}


def test_each_observation_gets_the_traces_of_its_own_seed(small_model, batch):
    out = small_model.sample(batch, num_samples=2, steps=2, seed=[4, 8, 4])
    for i, seed in enumerate([4, 8, 4]):
        alone = small_model.sample(rows(batch, i), num_samples=2, steps=2, seed=seed)
        torch.testing.assert_close(out[i : i + 1], alone, rtol=0, atol=1e-5)
    assert small_model.sample(rows(batch, 0), 2, 2, seed=[4]).equal(
        small_model.sample(rows(batch, 0), 2, 2, seed=4)
    )


def test_a_seed_list_of_the_wrong_length_is_refused(small_model, batch):
    with pytest.raises(InputError, match="one seed per observation"):
        small_model.sample(batch, steps=1, seed=[1, 2])
