"""Process pools that are safe to start from a process with native thread pools running."""

from __future__ import annotations

import multiprocessing as mp


def pool_context(preload: tuple[str, ...] = ()) -> mp.context.BaseContext:
    """The multiprocessing context for worker processes: never ``fork``.

    A child forked after OpenCV, Open3D, onnxruntime or Ray started their thread pools in this
    process can wait forever on a lock one of those threads held at the fork (a test session
    that ran Ray and then cut a training cache hung so). The fork server starts clean and forks
    the workers from there; ``spawn`` where there is none.

    Args:
        preload: modules the fork server imports once, so that each worker starts with them.
    """
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        if preload:
            ctx.set_forkserver_preload(list(preload))
        return ctx
    return mp.get_context("spawn")
