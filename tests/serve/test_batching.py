"""tracegen.serve.batching and .inference: concurrent requests are batched within the size bound, never
across incompatible keys, one failure stays alone, withdrawn jobs do not run; and a batched request
gets the traces ``TraceGen.predict`` gives it alone for the same seed."""

import asyncio
import threading

import numpy as np
import pytest

from tracegen.serve.batching import DynamicBatcher, QueueFullError
from tracegen.serve.config import Limits
from tracegen.serve.inference import predict_batch
from tracegen.serve.schema import parse_predict
from tracegen.serve.wire import encode_array

# Batched CPU kernels sum in another order than a batch of one: ~1e-7 apart in image fractions (fp32).
BATCH_ATOL = 1e-5


def run_jobs(items, keys, max_batch=4, max_wait_s=0.05, fail=None, cancel=()):
    """Submit all items at once; returns (results or exceptions, batches as run)."""
    batches = []

    def run_batch(batch):
        batches.append(list(batch))
        if fail is not None and fail in batch:
            raise ValueError(f"bad item {fail}")
        return [f"done {x}" for x in batch]

    async def main():
        batcher = DynamicBatcher(run_batch, max_batch, max_wait_s, max_queue=100)
        batcher.start()
        futures = [batcher.submit(x, k) for x, k in zip(items, keys, strict=True)]
        for i in cancel:
            futures[i].cancel()
        out = await asyncio.gather(*futures, return_exceptions=True)
        await batcher.stop()
        return out

    return asyncio.run(main()), batches


def test_concurrent_jobs_are_batched_up_to_max_batch():
    results, batches = run_jobs(list(range(10)), [0] * 10, max_batch=4)
    assert [len(b) for b in batches] == [4, 4, 2]
    assert results == [f"done {i}" for i in range(10)]  # each caller gets its own result


def test_jobs_with_different_keys_never_share_a_batch():
    _, batches = run_jobs(list(range(6)), ["a", "b", "a", "b", "a", "c"], max_batch=8)
    assert sorted(map(sorted, batches)) == [[0, 2, 4], [1, 3], [5]]


def test_a_full_batch_does_not_wait_for_the_latency_bound():
    async def main():
        batcher = DynamicBatcher(lambda b: list(b), max_batch=2, max_wait_s=30.0, max_queue=10)
        batcher.start()
        out = await asyncio.wait_for(asyncio.gather(batcher.submit(1, 0), batcher.submit(2, 0)), 10)
        await batcher.stop()
        return out

    assert asyncio.run(main()) == [1, 2]


def test_a_failing_request_fails_alone():
    results, batches = run_jobs(["a", "bad", "c"], [0, 0, 0], fail="bad")
    assert results[0] == "done a" and results[2] == "done c"
    assert isinstance(results[1], ValueError)
    assert batches[0] == ["a", "bad", "c"] and ["bad"] in batches  # retried one by one


def test_withdrawn_jobs_are_not_run():
    results, batches = run_jobs([1, 2, 3], [0, 0, 0], cancel=(1,))
    assert [x for b in batches for x in b] == [1, 3]
    assert isinstance(results[1], asyncio.CancelledError)


def test_a_full_queue_is_refused():
    async def main():
        batcher = DynamicBatcher(lambda b: list(b), max_batch=1, max_wait_s=0, max_queue=2)
        batcher.submit(1, 0)
        batcher.submit(2, 0)
        with pytest.raises(QueueFullError):
            batcher.submit(3, 0)

    asyncio.run(main())


def requests_for(observation, seeds, samples=2, depth=True):
    out = []
    for i, seed in enumerate(seeds):
        rgb, d, K = observation(seed=i)
        body = {"rgb": encode_array(rgb, True), "instruction": ["pick", "push it left", "wipe"][i % 3]}
        if depth:
            body.update(depth=encode_array(d, True), depth_unit="m", K=K.tolist())
        out.append(parse_predict({**body, "samples": samples, "seed": seed}, Limits()))
    return out


@pytest.mark.parametrize("depth", [True, False])
def test_a_batched_request_gets_what_predict_gives_it_alone(model, make_observation, depth):
    reqs = requests_for(make_observation, [5, 9, 5], depth=depth)
    batched = predict_batch(model, reqs)
    assert all(p.batch_size == 3 for p in batched)
    for req, got in zip(reqs, batched, strict=True):
        ref = model.predict(req.rgb, req.depth, req.instruction, K=req.K, num_samples=2, seed=req.seed)
        alone = predict_batch(model, [req])[0]
        for a, b, c in zip(got.traces, ref, alone.traces, strict=True):
            assert np.array_equal(c.uvz, b.uvz)  # a batch of one is predict, bit for bit
            np.testing.assert_allclose(a.uvz, b.uvz, rtol=0, atol=BATCH_ATOL)
            assert c.meta.extra == b.meta.extra  # the end-effector track too, bit for bit
            ea, eb = a.meta.extra.pop("ee_uvz", None), dict(b.meta.extra).pop("ee_uvz", None)
            assert (ea is None) == (eb is None)
            if ea is not None:  # batched convolutions may round differently
                np.testing.assert_allclose(np.asarray(ea), np.asarray(eb), rtol=0, atol=BATCH_ATOL)
            assert a.meta.extra == {k: v for k, v in b.meta.extra.items() if k != "ee_uvz"}
            assert a.has_depth == b.has_depth == depth
    # different seeds really give different traces (the per-request noise is not shared)
    assert not np.allclose(batched[0].traces[0].uvz, batched[1].traces[0].uvz, atol=1e-3)


def test_concurrent_http_requests_are_batched_and_answer_like_sequential_ones(
    server, client, token, make_observation
):
    rgb, depth, K = make_observation(seed=4)
    seeds = [11, 12, 13, 14]
    sequential = [client.predict_samples(rgb, "pick", depth=depth, K=K, seed=s) for s in seeds]
    assert all(p.timing["batch_size"] == 1 for p in sequential)
    results = [None] * len(seeds)
    barrier = threading.Barrier(len(seeds))

    def call(i):
        from tracegen.client import TraceGenClient

        barrier.wait()
        results[i] = TraceGenClient(server.url, token).predict_samples(
            rgb, "pick", depth=depth, K=K, seed=seeds[i]
        )

    threads = [threading.Thread(target=call, args=(i,)) for i in range(len(seeds))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert max(p.timing["batch_size"] for p in results) > 1  # the server did batch them
    for got, ref in zip(results, sequential, strict=True):
        np.testing.assert_allclose(got.trace.uvz, ref.trace.uvz, rtol=0, atol=BATCH_ATOL)
