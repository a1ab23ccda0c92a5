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
