"""Running a batch on this machine: in-process (one worker) or with worker processes.

Both engines share :class:`BatchRun` (admission of tasks, i.e. resume skips; recording of
outcomes in the journal or on stdout; totals; progress) and a :class:`Feeder` thread that reads
the task source (a discovered list, or stdin as it arrives), skips complete frames, warms the
page cache with the next frames' files while the network runs, and hands tasks on through a
bounded queue: memory stays bounded and no result is kept after it is recorded.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.connection
import queue
import signal
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

from spdpose.batch import procpool
from spdpose.batch.journal import Journal
from spdpose.batch.procpool import threads_per_worker
from spdpose.batch.ray_engine import run_ray
from spdpose.batch.summary import BatchStats
from spdpose.batch.types import FrameOutcome, FrameTask, WorkConfig
from spdpose.batch.work import FrameWorker
from spdpose.errors import InputError
from spdpose.runtime.processes import pool_context

ENGINES = ("local", "ray")
#: Tasks queued ahead per worker (read-ahead depth).
READ_AHEAD = 2
_POLL_S = 0.2
_COMPANIONS = ("_mask.png", "_meta.txt", "_coord.png")




class _RateColumn(ProgressColumn):
    """Frames per second of a progress task."""

    def render(self, task) -> Text:
        speed = task.finished_speed or task.speed
        return Text("-- frames/s" if speed is None else f"{speed:.1f} frames/s")


@dataclass
class RunOptions:
    """How a batch reports.

    Attributes:
        console: the stderr console (quiet with ``--quiet``).
        journal: the output folder's journal; None when documents go to ``stdout``.
        stdout: where JSON Lines go when there is no journal.
        total: number of frames when known (folder input), for the progress bar.
        progress: show a progress bar (only on a terminal and not quiet).
    """

    console: Console
    journal: Journal | None = None
    stdout: TextIO | None = None
    total: int | None = None
    progress: bool = False


class BatchRun:
    """The bookkeeping of one batch, shared by every engine; thread-safe."""

    def __init__(self, options: RunOptions):
        self.options = options
        self.stats = BatchStats()
        self._lock = threading.Lock()
        self._progress: Progress | None = None
        self._bar = None

    @contextlib.contextmanager
    def reporting(self) -> Iterator[BatchRun]:
        """Show the progress bar (when enabled) while the batch runs; stop the clock after."""
        console = self.options.console
        enabled = self.options.progress and console.is_terminal and not console.quiet
        with Progress(TextColumn("frames"), BarColumn(), MofNCompleteColumn(), _RateColumn(),
                      TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                      console=console, disable=not enabled, transient=False) as progress:
            self._progress = progress
            self._bar = progress.add_task("frames", total=self.options.total)
            self.stats.started = time.perf_counter()
            try:
                yield self
            finally:
                self.stats.finished = time.perf_counter()
                self._progress = None

    def _advance(self) -> None:
        if self._progress is not None:
            self._progress.advance(self._bar)

    def admit(self, task: FrameTask) -> bool:
        """Whether the task must run; False (counted as skipped) when its output is complete."""
        journal = self.options.journal
        if journal is None or not journal.is_complete(task):
            return True
        with self._lock:
            journal.skip(task)
            self.stats.skipped += 1
            self._advance()
        return False

    def finish(self, outcome: FrameOutcome) -> None:
        """Record a finished frame: journal or stdout, totals, progress, an error line."""
        with self._lock:
            journal = self.options.journal
            if journal is not None:
                journal.record(outcome)
            elif outcome.ok and self.options.stdout is not None:
                self.options.stdout.write(outcome.line + "\n")
                self.options.stdout.flush()
            self.stats.add(outcome)
            if not outcome.ok:
                self.options.console.print(Text.assemble(("failed: ", "bold red"), outcome.error or ""),
                                           soft_wrap=True)
            self._advance()


def warm_files(task: FrameTask) -> None:
    """Read a frame's files once so that they are in the page cache when the worker decodes
    them (read-ahead; errors are left for the worker to report).
    """
    rgb = Path(task.rgb)
    paths = [rgb, Path(task.depth)]
    stem = rgb.name
    for tag in ("_color", "_rgb"):
        if tag in stem:
            prefix = stem[: stem.rindex(tag)]
            paths += [rgb.with_name(prefix + suffix) for suffix in _COMPANIONS]
            break
    for path in paths:
        try:
            with open(path, "rb") as fh:
                while fh.read(1 << 20):
                    pass
        except OSError:
            pass


class Feeder(threading.Thread):
    """Reads tasks from a source, admits them (resume skips), warms their files and puts them
    into a bounded queue, then ``None`` to mark the end. An error of the source is kept in
    ``error`` and re-raised by the engine.

    Args:
        tasks: the task source (consumed lazily: stdin frames start before stdin closes).
        run: the batch bookkeeping.
        put: puts one item into the bounded queue; must honour ``timeout`` (raise queue.Full).
        on_dispatch: called with each task just before it is queued.
    """

    def __init__(self, tasks: Iterable[FrameTask], run: BatchRun, put, on_dispatch=None):
        super().__init__(name="spdpose-batch-feeder", daemon=True)
        self.tasks = tasks
        self.run_state = run
        self.put = put
        self.on_dispatch = on_dispatch
        self.stop = threading.Event()
        self.error: BaseException | None = None
        self.done = threading.Event()
        self.exhausted = False  # set by the consumer when it takes the end marker

    def _put(self, item: Any) -> bool:
        while not self.stop.is_set():
            try:
                self.put(item, timeout=_POLL_S)
                return True
            except queue.Full:
                continue
        return False

    def run(self) -> None:
        """Feed every task, then the end marker."""
        try:
            for task in self.tasks:
                if self.stop.is_set():
                    return
                if not self.run_state.admit(task):
                    continue
                if task.problem is None:
                    warm_files(task)
                if self.on_dispatch is not None:
                    self.on_dispatch(task)
                if not self._put(task):
                    return
        except BaseException as err:  # noqa: BLE001 - re-raised in the engine's thread
            self.error = err
        finally:
            self.done.set()
            self._put(None)


def run_inline(tasks: Iterable[FrameTask], config: WorkConfig, run: BatchRun) -> None:
    """One worker in this process, with the feeder reading ahead."""
    worker = FrameWorker(config)
    ahead: queue.Queue = queue.Queue(maxsize=READ_AHEAD)
    feeder = Feeder(tasks, run, ahead.put)
    feeder.start()
    try:
        while True:
            task = ahead.get()
            if task is None:
                break
            run.finish(worker.process(task))
    finally:
        feeder.stop.set()
        feeder.join(timeout=5)
    if feeder.error is not None:
        raise feeder.error


def _exit_description(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with code {code}"


@dataclass
class _Worker:
    """A worker process, its pipes, and the tasks sent to it in order (the first is running)."""

    wid: int
    proc: Any
    tasks: Any
    results: Any
    inflight: deque = field(default_factory=deque)
    ready: bool = False


class _ProcessPool:
    """Worker processes, each with its own pair of pipes and at most ``READ_AHEAD`` tasks sent
    ahead. A worker that dies is replaced: the frame it was running is tried once more on
    another worker (then recorded as failed, ``WorkerDied``) and the frames queued behind it are
    sent elsewhere. Separate pipes mean a killed worker cannot leave a shared lock taken.

    A worker that dies while loading the model ends the batch, unless another worker has loaded
    it already: then the model is not the cause (a kill, the out-of-memory killer), and the
    worker is replaced, at most ``workers`` times in a batch so that a repeating cause still
    ends it.
    """

    def __init__(self, config: WorkConfig, workers: int, run: BatchRun):
        self.config = config
        self.size = workers
        self.run = run
        self.threads = threads_per_worker(workers, config.threads)
        self.ctx = pool_context()
        self.workers: dict[int, _Worker] = {}
        self.retry: deque[FrameTask] = deque()
        self.crashes: dict[int, int] = {}
        self.next_id = 0
        self.loaded = False  # some worker has loaded the model
        self.load_deaths = 0  # workers replaced after dying while loading

    def start_worker(self) -> None:
        wid = self.next_id
        self.next_id += 1
        task_recv, task_send = self.ctx.Pipe(duplex=False)
        result_recv, result_send = self.ctx.Pipe(duplex=False)
        proc = self.ctx.Process(target=procpool.worker_main, name=f"spdpose-batch-{wid}",
                                args=(wid, self.config, self.threads, task_recv, result_send),
                                daemon=True)
        proc.start()
        task_recv.close()  # the child's ends: closed here so that its death reads as EOF
        result_send.close()
        self.workers[wid] = _Worker(wid, proc, task_send, result_recv)

    def _receive(self, worker: _Worker) -> None:
        try:
            kind, _, payload = worker.results.recv()
        except (EOFError, OSError):
            self._lost(worker)
            return
        if kind == procpool.MSG_READY:
            worker.ready = self.loaded = True
        elif kind == procpool.MSG_FATAL:
            raise InputError(None, f"a worker could not start: {payload}")
        elif kind == procpool.MSG_DONE:
            task = worker.inflight.popleft()
            assert task.index == payload.index
            self.crashes.pop(task.index, None)
            self.run.finish(payload)

    def _lost(self, worker: _Worker) -> None:
        """A worker's pipe closed: it died (or stopped after its end marker)."""
        del self.workers[worker.wid]
        worker.proc.join(timeout=5)
        worker.tasks.close()
        worker.results.close()
        if not worker.ready:
            if not self.loaded or self.load_deaths >= self.size:
                raise InputError(None, f"a worker process {_exit_description(worker.proc.exitcode)} "
                                 "while loading the model")
            # none of the frames sent ahead to it has run: they go on unchanged
            self.load_deaths += 1
            self.retry.extendleft(reversed(worker.inflight))
            self.start_worker()
            return
        if not worker.inflight:
            self.start_worker()
            return
        running = worker.inflight.popleft()
        self.retry.extendleft(reversed(worker.inflight))
        self.crashes[running.index] = self.crashes.get(running.index, 0) + 1
        if self.crashes[running.index] >= 2:
            self.run.finish(FrameOutcome.failure(
                running, f"{running.rgb}: the worker process {_exit_description(worker.proc.exitcode)} "
                "while processing this frame (twice)", "WorkerDied"))
        else:
            self.retry.appendleft(running)
        self.start_worker()

    def _next_task(self, ahead: queue.Queue, feeder: Feeder) -> FrameTask | None:
        if self.retry:
            return self.retry.popleft()
        try:
            task = ahead.get_nowait()
        except queue.Empty:
            return None
        if task is None:  # the feeder's end marker
            feeder.exhausted = True
            return None
        return task

    def _dispatch(self, ahead: queue.Queue, feeder: Feeder) -> None:
        for worker in sorted(self.workers.values(), key=lambda w: len(w.inflight)):
            while len(worker.inflight) < READ_AHEAD:
                task = self._next_task(ahead, feeder)
                if task is None:
                    return
                worker.inflight.append(task)
                try:
                    worker.tasks.send(task)
                except OSError:  # it died: its pipe's EOF hands its tasks on
                    break

    def execute(self, tasks: Iterable[FrameTask]) -> None:
        for _ in range(self.size):
            self.start_worker()
        ahead: queue.Queue = queue.Queue(maxsize=READ_AHEAD * self.size)
        feeder = Feeder(tasks, self.run, ahead.put)
        feeder.start()
        try:
            while True:
                self._dispatch(ahead, feeder)
                busy = any(w.inflight for w in self.workers.values())
                if feeder.exhausted and not self.retry and not busy:
                    break
                conns = {w.results: w for w in self.workers.values()}
                for conn in multiprocessing.connection.wait(list(conns), timeout=_POLL_S):
                    if conns[conn].wid in self.workers:
                        self._receive(conns[conn])
            for worker in self.workers.values():
                with contextlib.suppress(OSError):
                    worker.tasks.send(None)
            for worker in self.workers.values():
                worker.proc.join(timeout=10)
        finally:
            feeder.stop.set()
            self.shutdown()
            feeder.join(timeout=5)
        if feeder.error is not None:
            raise feeder.error

    def shutdown(self) -> None:
        for worker in self.workers.values():
            if worker.proc.exitcode is None:
                worker.proc.terminate()
                worker.proc.join(timeout=5)
            worker.tasks.close()
            worker.results.close()
        self.workers.clear()


def run_processes(tasks: Iterable[FrameTask], config: WorkConfig, workers: int, run: BatchRun) -> None:
    """``workers`` processes, each with its own Predictor and onnxruntime session."""
    _ProcessPool(config, workers, run).execute(tasks)


def run_batch(tasks: Iterable[FrameTask], config: WorkConfig, options: RunOptions, *,
              workers: int = 1, engine: str = "local", ray_address: str | None = None) -> BatchStats:
    """Run every task and record it; returns the totals.

    Args:
        tasks: the frames (a list, or a lazy iterator such as stdin's).
        config: the per-frame options.
        options: journal or stdout, console, progress.
        workers: worker processes (1: in this process) or Ray actors.
        engine: ``local`` or ``ray``.
        ray_address: Ray cluster address for ``engine='ray'`` (None: ``RAY_ADDRESS`` or a local
            instance).
    """
    if engine not in ENGINES:
        raise InputError("--engine", f"must be one of {', '.join(ENGINES)}, got {engine!r}")
    if workers < 1:
        raise InputError("--workers", f"must be at least 1, got {workers}")
    run = BatchRun(options)
    try:
        with run.reporting():
            if engine == "ray":
                run_ray(tasks, config, workers, run, address=ray_address)
            elif workers == 1:
                run_inline(tasks, config, run)
            else:
                run_processes(tasks, config, workers, run)
    finally:
        if options.journal is not None:
            options.journal.close()
    return run.stats
