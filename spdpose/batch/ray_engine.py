"""``--engine ray``: the same per-frame work as a Ray Data job, on a local Ray instance or a
cluster (the optional ``ray`` extra: ``pip install 'spdpose[ray]'``).

The driver (this process) discovers the frames, skips complete ones, and records outcomes in
the same journal as the local engines; ``--workers`` actors each hold one
:class:`~spdpose.batch.work.FrameWorker` (one model session) and write the frames' files
themselves, so the output folder and the input paths must be reachable under the same names
from every node (a shared file system); each actor works in the driver's working directory
when that exists on its node, so relative paths mean the same everywhere.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import Any

from spdpose.batch.procpool import available_cores, limit_threads
from spdpose.batch.types import FrameOutcome, FrameTask, WorkConfig
from spdpose.batch.work import FrameWorker
from spdpose.errors import InputError

RAY_HINT = ("the Ray engine needs Ray: pip install 'spdpose[ray]' (that is, 'ray[data]>=2.9'), "
            "or use --engine local")
#: Frames per Ray Data block, at most: outcomes stream back per block, and small blocks keep
#: the actors evenly busy.
BLOCK_FRAMES = 4


def import_ray() -> Any:
    """The ``ray`` module with Ray Data, or an InputError with the install hint."""
    try:
        import ray
        import ray.data  # noqa: F401 - Ray Data is a separate extra of ray
    except ImportError:
        raise InputError("--engine ray", RAY_HINT) from None
    return ray


class RayFrameWorker:
    """A Ray Data actor: one FrameWorker, rows ``{"task": json}`` to ``{"outcome": json}``.

    Args:
        config: the batch's per-frame options.
        threads: onnxruntime intra-op threads of this actor.
        cwd: the driver's working directory (entered when it exists on this node).
    """

    def __init__(self, config: WorkConfig, threads: int, cwd: str):

        limit_threads(threads)
        if os.path.isdir(cwd):
            os.chdir(cwd)
        self.worker = FrameWorker(config, threads=threads)

    def __call__(self, row: dict) -> dict:
        """Run one frame."""
        outcome = self.worker.process(FrameTask.from_json(row["task"]))
        return {"outcome": outcome.to_json()}


@contextmanager
def _quiet_logger(name: str) -> Iterator[None]:
    """Keep a logger's info and warning chatter (execution plans, progress-bar notices) off
    stderr while Ray Data runs.
    """
    logger = logging.getLogger(name)
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


def _init_ray(ray: Any, address: str | None, cores: int) -> bool:
    """Connect to (or start) Ray; returns whether this call started it."""
    if ray.is_initialized():
        return False
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                              "logging_level": "error"}
    local = address is None and not os.environ.get("RAY_ADDRESS")
    if local:
        kwargs["num_cpus"] = cores
    try:
        ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as err:
        raise InputError("--ray-address", f"cannot connect to Ray at {address or 'RAY_ADDRESS'} "
                         f"({str(err).strip().splitlines()[0][:200] if str(err).strip() else err})") from None
    return True


def run_ray(tasks: Iterable[FrameTask], config: WorkConfig, workers: int, run: Any, *,
            address: str | None = None) -> None:
    """Run the tasks as a Ray Data ``map`` over ``workers`` actors, recording each outcome as
    it streams back (completion order).

    Args:
        tasks: the frames (a line list is read to its end first).
        config: the per-frame options.
        workers: number of actors.
        run: the :class:`~spdpose.batch.runner.BatchRun` bookkeeping.
        address: Ray address (``auto``, ``ray://host:10001``); None: ``RAY_ADDRESS`` or a local
            instance with this machine's cores.
    """
    ray = import_ray()
    todo = [t for t in tasks if run.admit(t)]
    if not todo:
        return
    cores = available_cores()
    local = address is None and not os.environ.get("RAY_ADDRESS")
    threads = config.threads if config.threads > 0 else (max(1, cores // workers) if local else 1)
    started = _init_ray(ray, address, cores)
    try:
        context = ray.data.DataContext.get_current()
        context.enable_progress_bars = False
        if hasattr(context, "print_on_execution_start"):
            context.print_on_execution_start = False
        blocks = max(1, min(len(todo), max(4 * workers, -(-len(todo) // BLOCK_FRAMES))))
        dataset = ray.data.from_items([{"task": t.to_json()} for t in todo], override_num_blocks=blocks)
        dataset = dataset.map(RayFrameWorker, compute=ray.data.ActorPoolStrategy(size=min(workers, blocks)),
                              num_cpus=threads,
                              fn_constructor_kwargs={"config": config, "threads": threads,
                                                     "cwd": os.getcwd()})
        with _quiet_logger("ray.data"):
            try:
                for row in dataset.iter_rows():
                    run.finish(FrameOutcome.from_json(row["outcome"]))
            except ray.exceptions.RayError as err:
                first = str(err).strip().splitlines()[0][:300] if str(err).strip() else type(err).__name__
                raise InputError("--engine ray", f"the Ray job failed ({first}); finished frames "
                                 "are kept: rerun with --resume") from None
    finally:
        if started:
            ray.shutdown()
