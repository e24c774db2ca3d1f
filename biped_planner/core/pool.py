"""A pool of planning workers: Ray actors that each keep one Planner (NLP builds paid once per worker), or
the calling process alone (workers=1, no Ray). Used by the gait library build; studies may use it too.

    results = run_all(solve_one, jobs, workers=2)            # local Ray instance, 2 actors
    results = run_all(solve_one, jobs, address="auto")       # an existing Ray cluster
    results = run_all(solve_one, jobs, workers=1)            # sequential, in this process

`fn(planner, job)` must be a module-level function (pickled to the workers) and should catch its own
PlannerErrors: an exception raised by it stops the pool and is re-raised here.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TextIO, TypeVar

from .config import PlannerParams, RobotParams

if TYPE_CHECKING:
    from .planner import Planner

Job = TypeVar("Job")
Result = TypeVar("Result")
ProgressFn = Callable[[int, int, float], None]  # (done, total, elapsed_s)
# One BLAS thread per worker: a second one only spins on sched_yield (performance-notes.md) and steals
# the core another worker needs.
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


@dataclass(frozen=True)
class PlannerSpec:
    """What a worker needs to build its own Planner (a Planner holds CasADi objects: not sent over)."""

    robot: RobotParams | None = None
    params: PlannerParams | None = None
    ipopt_options: dict = field(default_factory=dict)

    def build(self) -> Planner:
        """A new Planner with these parameters."""
        from .planner import Planner

        return Planner(robot=self.robot, params=self.params, ipopt_options=dict(self.ipopt_options) or None)


def progress_bar(label: str = "", stream: TextIO = sys.stderr, width: int = 30) -> ProgressFn:
    """A one-line progress bar (carriage return; a newline when done): done / total, rate, time left."""

    def show(done: int, total: int, elapsed_s: float) -> None:
        filled = int(width * done / total) if total else width
        eta = elapsed_s / done * (total - done) if done else float("nan")
        stream.write(f"\r{label}[{'#' * filled}{'.' * (width - filled)}] {done}/{total} "
                     f"{elapsed_s:7.1f} s, {elapsed_s / max(done, 1):5.1f} s/job, {eta:6.0f} s left ")
        if done == total:
            stream.write("\n")
        stream.flush()

    return show


class _PlannerActor:
    """A Ray actor: one Planner, kept across jobs."""

    def __init__(self, spec: PlannerSpec) -> None:
        self.planner = spec.build()

    def run(self, fn: Callable[[Planner, Any], Any], job: Any) -> Any:
        return fn(self.planner, job)


def _connect(workers: int | None, address: str | None) -> int:
    """Start (or join) Ray; the number of actors to create."""
    import ray

    if not ray.is_initialized():
        runtime_env = {"env_vars": WORKER_ENV}
        if address:
            ray.init(address=address, runtime_env=runtime_env, log_to_driver=False)
        else:
            ray.init(num_cpus=workers or os.cpu_count(), include_dashboard=False, log_to_driver=False,
                     runtime_env=runtime_env)
    cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
    return min(workers or cpus, cpus)


def imap_unordered(fn: Callable[[Planner, Job], Result], jobs: Iterable[Job], *, workers: int | None = None,
                   address: str | None = None, spec: PlannerSpec | None = None,
                   progress: ProgressFn | None = None) -> Iterator[tuple[int, Result]]:
    """(index, fn(planner, job)) as each job finishes. workers=1 without address: this process, no Ray;
    otherwise Ray actors (a local instance of `workers` CPUs, default all, or the cluster at address)."""
    jobs = list(jobs)
    spec = spec or PlannerSpec()
    t0 = time.perf_counter()
    if progress:
        progress(0, len(jobs), 0.0)
    if not jobs:
        return
    if workers == 1 and address is None:
        planner = spec.build()
        for i, job in enumerate(jobs):
            yield i, fn(planner, job)
            if progress:
                progress(i + 1, len(jobs), time.perf_counter() - t0)
        return
    import ray

    n_actors = min(_connect(workers, address), len(jobs))
    actor_cls = ray.remote(num_cpus=1)(_PlannerActor)
    actors = [actor_cls.remote(spec) for _ in range(n_actors)]
    pending: dict[Any, tuple[int, Any]] = {}  # object ref -> (job index, actor)
    queue = iter(enumerate(jobs))
    try:
        for actor in actors:  # one job in flight per actor: the next goes to whichever frees first
            for i, job in queue:
                pending[actor.run.remote(fn, job)] = (i, actor)
                break
        done = 0
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            i, actor = pending.pop(ready[0])
            result = ray.get(ready[0])
            for j, job in queue:
                pending[actor.run.remote(fn, job)] = (j, actor)
                break
            done += 1
            if progress:
                progress(done, len(jobs), time.perf_counter() - t0)
            yield i, result
    finally:
        for actor in actors:
            ray.kill(actor)


def run_all(fn: Callable[[Planner, Job], Result], jobs: Iterable[Job], *, workers: int | None = None,
            address: str | None = None, spec: PlannerSpec | None = None,
            progress: ProgressFn | None = None) -> list[Result]:
    """fn(planner, job) for every job, results in job order (see imap_unordered)."""
    jobs = list(jobs)
    out: list[Any] = [None] * len(jobs)
    for i, result in imap_unordered(fn, jobs, workers=workers, address=address, spec=spec, progress=progress):
        out[i] = result
    return out


_PROCESS_PLANNER: Any = None  # a planner process's own Planner (PlannerProcesses)
_PROCESS_CANCEL: Any = None  # its pool's cancelled generation (a shared integer)
_PROCESS_REPORTS: Any = None  # its pool's queue of (tag, progress) reports
_PROCESS_BARRIER: Any = None  # its pool's barrier: one job on every process (on_every_process)


def _exit_with_parent() -> None:
    """A planner process ends when the process that started it does: a node killed outright (SIGKILL) cannot shut
    its pool down, and its processes would otherwise wait for jobs for ever (seen after the test suite: two
    300 MB processes left with parent 1)."""
    import multiprocessing
    import threading

    parent = multiprocessing.parent_process()
    if parent is not None:
        threading.Thread(target=lambda: (parent.join(), os._exit(0)), name="exit-with-parent", daemon=True).start()


def _start_planner_process(spec: PlannerSpec, cancel: Any, reports: Any, barrier: Any) -> None:
    global _PROCESS_PLANNER, _PROCESS_CANCEL, _PROCESS_REPORTS, _PROCESS_BARRIER
    _exit_with_parent()
    os.environ.update(WORKER_ENV)  # before CasADi and OpenBLAS load
    _PROCESS_PLANNER, _PROCESS_CANCEL, _PROCESS_REPORTS, _PROCESS_BARRIER = spec.build(), cancel, reports, barrier


def _after_barrier(planner: Planner, job: tuple, cancel: Any, report: Callable) -> Any:
    """on_every_process's job: wait until every process holds one, then run it (so each process runs one)."""
    fn, inner, timeout_s = job
    _PROCESS_BARRIER.wait(timeout_s)
    return fn(planner, inner, cancel, report)


class _Cancelled:
    """A job's cancel flag in a planner process (is_set, as threading.Event): its pool cancelled its generation."""

    def __init__(self, cancelled: Any, generation: int) -> None:
        self.cancelled, self.generation = cancelled, generation

    def is_set(self) -> bool:
        return self.cancelled.value >= self.generation


def _in_planner_process(fn: Callable[..., Any], job: Any, tag: Any, generation: int = 0) -> Any:
    """fn(planner, job, cancel, report) in a planner process (report(value): (tag, value) to the pool's reports());
    an exception comes back as (class, args, attributes): the planner's errors take other arguments than their
    message, so they are rebuilt, not unpickled."""
    def report(value: Any) -> None:
        _PROCESS_REPORTS.put((tag, value))

    try:
        return True, fn(_PROCESS_PLANNER, job, _Cancelled(_PROCESS_CANCEL, generation), report)
    except Exception as exc:  # noqa: BLE001  sent back to the caller
        state = {k: v for k, v in vars(exc).items() if k != "plan"}
        try:
            import pickle

            pickle.dumps(state)
        except Exception:  # noqa: BLE001
            state = {}
        return False, (type(exc), exc.args, state)


def _rebuilt(cls: type, args: tuple, state: dict) -> BaseException:
    exc = cls.__new__(cls)
    exc.args = args
    exc.__dict__.update(state)
    return exc


def _unwrapped(inner: Any) -> Any:
    """A future resolving to the planner process's answer: its value, or its error rebuilt and raised."""
    from concurrent.futures import Future

    outer: Future = Future()

    def done(f: Any) -> None:
        try:
            ok, value = f.result()
        except BaseException as exc:  # noqa: BLE001  e.g. BrokenProcessPool: the process died
            outer.set_exception(exc)
            return
        if ok:
            outer.set_result(value)
        else:
            outer.set_exception(_rebuilt(*value))

    inner.add_done_callback(done)
    return outer


class PlannerProcesses:
    """Planner processes on this machine (spawned, one Planner each, kept across jobs: their NLP builds are paid
    once per process): a walk's transient steps solved side by side (core.walk.plan_walk's pool). CasADi work on
    two threads of one process at once can crash (core.planner), so side by side means processes.

        pool = PlannerProcesses(PlannerSpec(params=planner.params), workers=2)
        future = pool.submit(fn, job, tag)  # fn(planner, job, cancel, report), module-level; a concurrent Future
        pool.reports()                      # [(tag, value)] each job's report(value) calls so far
        pool.cancel_running()               # every running job stops within one IPOPT iteration
    """

    def __init__(self, spec: PlannerSpec | None = None, workers: int = 2) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        context = multiprocessing.get_context("spawn")  # not fork: the parent holds CasADi, DDS and threads
        self.workers = workers
        self._cancel = context.Value("q", -1)  # jobs of this generation and earlier are cancelled
        self._generation = 0
        self._reports = context.Queue()
        self._barrier = context.Barrier(workers)
        self._executor = ProcessPoolExecutor(workers, mp_context=context, initializer=_start_planner_process,
                                             initargs=(spec or PlannerSpec(), self._cancel, self._reports,
                                                       self._barrier))

    def submit(self, fn: Callable[..., Any], job: Any, tag: Any = None) -> Any:
        """Run fn(planner, job, cancel, report) in a planner process; returns a future (.result() raises its
        error); report(value) makes (tag, value) one of reports()."""
        return _unwrapped(self._executor.submit(_in_planner_process, fn, job, tag, self._generation))

    def on_every_process(self, fn: Callable[..., Any], job: Any, timeout_s: float = 600.0) -> list[Any]:
        """fn(planner, job, cancel, report) once on each process (e.g. its NLP builds at start-up: the processes
        start with it); the futures. A process busy for longer than timeout_s makes the others' jobs fail."""
        return [self.submit(_after_barrier, (fn, job, timeout_s)) for _ in range(self.workers)]

    def reports(self) -> list[tuple[Any, Any]]:
        """The (tag, value) reports the jobs sent since the last call, oldest first."""
        import queue

        out = []
        while True:
            try:
                out.append(self._reports.get_nowait())
            except (queue.Empty, OSError, ValueError):
                return out

    def cancel_running(self) -> None:
        """Cancel every job submitted so far, running or queued (a planner job raises PlanCancelledError within
        one IPOPT iteration, a queued one when it starts); jobs submitted from now on run."""
        self._cancel.value = self._generation
        self._generation += 1

    def close(self) -> None:
        """Stop the processes (running jobs are cancelled first)."""
        self.cancel_running()
        self._executor.shutdown(wait=False, cancel_futures=True)


def shutdown() -> None:
    """Stop the Ray instance this process started or joined (no-op without Ray)."""
    if "ray" in sys.modules:
        import ray

        if ray.is_initialized():
            ray.shutdown()
