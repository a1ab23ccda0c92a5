"""The entry point of a batch worker process (spawned).

Only the standard library is imported at the top: the process sets its thread limits from the
batch's thread count *before* numpy, OpenCV and onnxruntime load.
"""

from __future__ import annotations

import os
import signal
from typing import Any

from spdpose.batch.types import WorkConfig

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                    "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")

MSG_READY = "ready"
MSG_FATAL = "fatal"
MSG_DONE = "done"


def available_cores() -> int:
    """CPU cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def threads_per_worker(workers: int, threads: int = 0) -> int:
    """The onnxruntime intra-op threads of each worker: ``threads`` when given, else the cores
    shared out (at least one each).
    """
    return threads if threads > 0 else max(1, available_cores() // max(1, workers))


def limit_threads(threads: int) -> None:
    """Cap the math libraries of this process to ``threads`` (call before importing them)."""
    if threads > 0:
        for name in THREAD_VARIABLES:
            os.environ[name] = str(threads)


def worker_main(worker_id: int, config: WorkConfig, threads: int, tasks: Any, results: Any) -> None:
    """Run the frames that arrive on the ``tasks`` pipe, in order, until ``None`` arrives.

    Messages on the ``results`` pipe are ``(kind, worker_id, payload)``: ``ready`` once the model
    is loaded, ``fatal`` with a message when it cannot be, and ``done`` with each task's
    :class:`~spdpose.batch.types.FrameOutcome`.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops us
    limit_threads(threads)
    try:
        import cv2

        cv2.setNumThreads(max(threads, 1))
        from spdpose.batch.work import FrameWorker

        worker = FrameWorker(config, threads=threads)
    except Exception as err:  # noqa: BLE001 - reported to the parent, which stops the batch
        results.send((MSG_FATAL, worker_id, str(err) or type(err).__name__))
        return
    results.send((MSG_READY, worker_id, None))
    while True:
        try:
            task = tasks.recv()
        except EOFError:  # the parent is gone
            return
        if task is None:
            return
        results.send((MSG_DONE, worker_id, worker.process(task)))
