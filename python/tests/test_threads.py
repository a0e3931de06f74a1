"""The engine steps with the GIL released: Python threads run meanwhile, and two batches
step in two threads at once."""

import threading
import time

import numpy as np

import paramix
from conftest import held


def test_python_runs_while_the_engine_steps():
    envs = paramix.VecEnv("octorotor", 512, backend="cpu-serial", config={"decision": {"every": 1}})
    envs.reset()
    a = held(envs, [0.5, 0.1, 0.5, 0.1])
    span = {}

    def engine():
        span["in"] = time.perf_counter()
        envs.step_k(a, 400)
        span["out"] = time.perf_counter()

    ticks = []
    worker = threading.Thread(target=engine)
    worker.start()
    while worker.is_alive():
        ticks.append(time.perf_counter())
        time.sleep(0.001)
    worker.join()
    d = span["out"] - span["in"]
    assert d > 0.02, "the engine call is too short to tell"
    # with the GIL held for the call, this thread could not tick inside it at all
    inside = [t for t in ticks if span["in"] + 0.1 * d < t < span["out"] - 0.1 * d]
    assert len(inside) >= 3, (len(inside), len(ticks), d)


def test_two_batches_step_in_two_threads():
    batches = [paramix.VecEnv("pendulum", 64, backend="cpu") for _ in range(2)]
    results = [None, None]

    def run(i):
        batches[i].reset(seed=5)
        results[i] = batches[i].step_k(np.full((64, 1), 0.5, np.float32), 300).reward_sum

    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    np.testing.assert_array_equal(results[0], results[1])
