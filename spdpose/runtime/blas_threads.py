"""Numpy's BLAS held to one thread while spdpose's numpy work runs between onnxruntime calls.

Why: after a multi-threaded product, OpenBLAS's worker threads busy-wait for a while (about
2^28 cycles, a tenth of a second here) before they sleep. On a machine with few cores they take
those cores from the onnxruntime session that runs next, and from the segmenter of the next
frame: with two cores, a DeformNet run right after the ``softmax(assign) @ shape`` product ran
beside a spinning worker (BENCHMARKS.md, "BLAS threads", measures what holding BLAS to one
thread gains). The products spdpose makes between network runs (the assignment's product,
RANSAC's scoring) are small, so one BLAS thread costs them little and frees the cores for
onnxruntime's own pool.

``threadpoolctl`` changes the thread count of the BLAS that numpy loaded, for the duration of a
``with`` block, and restores it afterwards. It is process-wide while the block runs: code that
calls numpy from other Python threads at the same time sees one BLAS thread too.
"""

from __future__ import annotations

from threadpoolctl import ThreadpoolController


class SerialBlas:
    """Makes ``with`` blocks inside which numpy's BLAS uses one thread.

    >>> serial = SerialBlas()
    >>> with serial():
    ...     pass  # numpy products here run on one BLAS thread

    Blocks may nest. Creating one inspects the loaded libraries (about 0.3 ms); entering a
    block costs about 10 us.
    """

    def __init__(self) -> None:
        self._controller = ThreadpoolController()

    def __call__(self):
        """A context manager: one BLAS thread inside, the previous counts restored after."""
        return self._controller.limit(limits=1, user_api="blas")

    def threads(self) -> list[int]:
        """The current thread count of each loaded BLAS (empty when numpy has none)."""
        return [lib["num_threads"] for lib in self._controller.info() if lib["user_api"] == "blas"]
