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
    t0 = time.perf_counter()
    envs.step_k(a, 40)
    alone = time.perf_counter() - t0
    done = threading.Event()
    ticks = 0

    def engine():
        envs.step_k(a, 400)
        done.set()

    worker = threading.Thread(target=engine)
    worker.start()
    while not done.is_set():
        ticks += 1
        time.sleep(0.001)
    worker.join()
    # about 10 × `alone` of stepping, with the main thread ticking all along: with the GIL
    # held it could not tick until the call returned
    assert alone > 0.002, "the engine call is too short to tell"
    assert ticks >= 0.2 * (10 * alone) / 0.0011, (ticks, alone)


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
