"""The local schedulers of :func:`~flm_exu.study.runner.run_cases`: the default
:class:`AdaptiveScheduler` (this process runs the cases, workers are started only where they
pay) and :class:`PoolScheduler` (``jobs=N``: N worker processes, one case each at a time).

The default (jobs=None) on a machine of 2 or more cores. A worker costs 1-2 s to start
(interpreter, numpy, scipy, numba, Exudyn, NGsolve), compiles the AMM's numba kernels again
unless the parent has already written them to numba's cache, and rebuilds what the parent
keeps in memory (CMS meshes and FE imports shared by several bases); AMM cases take
milliseconds once compiled. So the parent runs the cases itself, first of all the first case
of each model (imports, numba compile, first basis: the warm-up) and a second one that
starts the model's cost per case (the mean of its warm runs here). A worker is started only
on an idle core (by the load average) and only when the work left in cases dearer than
_LOCAL_CASE_MAX exceeds _WORKER_PAYS; it gets only those cases, from the back of the list,
while the parent keeps working from the front. Measured on the paper study (2 shared
cores, empty result and basis caches, warm numba cache, about 12 s of dear CMS work): at a
load average of 3.6-4.9 (no idle core) one process took 25.6 and 19.6 s, a forced worker
37.8 and 33.7 s (it only split this process's share of the cores), hence the load rule.
With a free core each: the runner used 16.4 s of CPU and the worker 8.7 s (its start and
its own FE imports included) against 21-23 s for one process, so a worker is estimated to
save about a quarter there (not measured in wall time: the machine was never idle).
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.connection
import time

from .cases import Case, _run_one
from .cores import _idle_cores
from .preparations import _PREPARE, _Group, _preparations
from .summary import RunReport
from .workers import _stop_workers, _Worker

_log = logging.getLogger(__package__)      # one logger for the study runner: flm_exu.study

# read when used (not when a scheduler is made), so that a test may change them
_LOCAL_CASE_MAX = 0.25    # [s] a case this cheap (once warm) is never sent to a worker
_WORKER_PAYS = 5.0        # [s] of dear work left before a worker is started: about twice
                          # its start-up and cold imports (2.5 s of CPU)


class AdaptiveScheduler:
    """Run the cases in this process and start up to ``max_workers`` workers where they pay
    (the default, ``jobs=None``, on 2 or more cores).

    Rules, in the order they are applied:

    - **What runs here.** This process runs every case whose preparation (see below) is not
      left to anyone else, choosing in this order: a model's first and second case (the
      first warms the process up: imports, numba compile, first CMS basis; the second starts
      the model's cost per case, the mean of its warm runs here, :attr:`cost`), then the
      cheap cases (a warm cost at most ``_LOCAL_CASE_MAX``), then the dear ones from the
      front of the list; when none is left, a case of the cheapest preparation group no one
      has taken (this process takes the group and prepares all of it at once).
    - **When a worker is started.** Only on an idle core (:func:`_idle_cores`, asked once,
      before our workers add to the load: :attr:`allowed`), at most ``max_workers``, and
      only while the warm cost of the dear cases left exceeds ``_WORKER_PAYS`` and they
      outnumber the workers. A worker gets only dear cases, from the back of the list, one at
      a time, while this process works from the front.
    - **When preparations are given.** If a core is idle and the one-off preparations
      (groups of :func:`_preparations`, e.g. the CMS bases of one mesh) cost more than
      ``_WORKER_PAYS`` in all, one worker is started at once (its start overlaps our work)
      and is given whole groups, the dearest first; any worker that asks for work gets a
      group no one has taken before a case. A case whose group the worker has waits until
      it is done (then its basis comes from the cache). A worker that has only prepared
      (:attr:`preparers`) is left idle rather than given a case unless the dear work left
      exceeds ``_WORKER_PAYS``: a case would import and compile its model there.
    - **A dead worker.** One that dies running a case fails only that case (its message
      names the signal); one that dies preparing, or before reading its task, leaves its
      group to this process (the group is marked done: its cases prepare what they need
      when they run) and its case to the others. It is not replaced at once; a new worker
      may be started by the rule above.
    - **Stopping.** At the end the workers are asked to stop; on an interrupt or an error
      here the results that have arrived are kept and every worker is stopped at once
      (:func:`_salvage_and_stop`).

    Parameters
    ----------
    todo : dict
        Case key -> :class:`Case` of the cases to compute, in study order.
    finish : callable
        ``finish(key, result, message)``, called once per case (result None: it failed).
    bar : tqdm
        Progress bar, advanced once per case.
    max_workers : int
        Most worker processes to start.
    report : RunReport
        Counts ``workers_started``, ``in_workers`` and ``prepared_in_workers``.
    cores : int
        Cores this process may use.
    since : tuple of int or None
        :func:`~flm_exu.study.cores._cpu_sample` when the run started (for the idle cores).

    Attributes
    ----------
    pending : list of (key, Case)
        Cases not yet run nor given to a worker, in study order.
    runs : dict
        Model -> cases run in this process.
    warm : dict
        Model -> wall times of its warm cases (all but the first) run here [s].
    cost : dict
        Model -> the mean of :attr:`warm` [s]; a model without one is cheap.
    workers : list of _Worker
        Live workers; ``worker.key`` is its task's key (``_PREPARE + group`` for a
        preparation), None when idle.
    groups : dict
        Group id -> :class:`_Group` (its owner: None, "here" or "worker", and whether done);
        empty when no core is idle.
    group_of : dict
        Case key -> the group id of the preparation it needs.
    allowed : int
        Most workers: ``max_workers`` capped at the idle cores.
    preparers : set of _Worker
        Workers that have prepared and run no case yet.
    """

    def __init__(self, todo: dict, finish, bar, max_workers: int, report: RunReport,
                 cores: int, since: tuple[int, int] | None):
        self.finish, self.bar, self.report = finish, bar, report
        self.context = multiprocessing.get_context("spawn")
        self.pending: list = list(todo.items())
        self.runs: dict[str, int] = {}
        self.warm: dict[str, list] = {}
        self.cost: dict[str, float] = {}
        self.workers: list[_Worker] = []
        self.groups, self.group_of = _preparations(todo)    # imports the models (needed anyway)
        self.allowed = min(max_workers, _idle_cores(cores, since))   # before ours add to the load
        if not self.allowed:
            self.groups, self.group_of = {}, {}
        self.preparers: set = set()

    # ------------------------------------------------------------------ what a case is
    def _dear(self, case: Case) -> bool:
        return self.cost.get(case.model, 0.0) > _LOCAL_CASE_MAX

    def _group(self, key: str) -> _Group | None:
        return self.groups.get(self.group_of.get(key, ""))

    def _waiting(self, key: str) -> bool:
        """The case needs a preparation the worker has not finished."""
        group = self._group(key)
        return group is not None and group.owner == "worker" and not group.done

    def _unclaimed(self, key: str) -> bool:
        group = self._group(key)
        return group is not None and group.owner is None

    def _left_in_dear(self) -> float:
        return sum(self.cost[c.model] for _, c in self.pending if self._dear(c))

    # ------------------------------------------------------------------------ choices
    def _next_here(self) -> int | None:
        """Index of the case the parent runs next: among those that need no preparation
        left to anyone else, a model's first and second case (warm-up and cost), then the
        cheap ones, then the dear ones from the front; then a case of the cheapest group no
        one has taken (this process takes it); None if every case left waits for a
        worker."""
        ready = [(i, c) for i, (k, c) in enumerate(self.pending)
                 if not self._waiting(k) and not self._unclaimed(k)]
        for wanted in (lambda c: self.runs.get(c.model, 0) < 2, lambda c: not self._dear(c)):
            for i, case in ready:
                if wanted(case):
                    return i
        if ready:
            return ready[0][0]
        free = [(self.groups[self.group_of[k]].cost, i) for i, (k, _) in enumerate(self.pending)
                if self._unclaimed(k)]
        if free:
            i = min(free)[1]
            self.groups[self.group_of[self.pending[i][0]]].owner = "here"
            return i
        return None

    def _give_prepare(self, worker: _Worker) -> bool:
        """Give the worker the dearest group no one has taken; False if there is none."""
        free = [(g.cost, gid) for gid, g in self.groups.items() if g.owner is None]
        if not free:
            return False
        gid = max(free)[1]
        group = self.groups[gid]
        group.owner = "worker"
        try:
            worker.give(_PREPARE + gid, group.task())
        except (BrokenPipeError, EOFError, OSError):   # died before reading it
            group.done = True                          # its cases prepare it here
            self._drop(worker)
        return True

    def _give_dear(self, worker: _Worker) -> None:
        """Give the worker a group to prepare, else the last dear case that waits for no
        preparation, else nothing (it stays idle)."""
        worker.key = None
        if self._give_prepare(worker):
            return
        if worker in self.preparers and self._left_in_dear() <= _WORKER_PAYS:
            return     # idle: a case would import and compile its model there (numba)
        for i in range(len(self.pending) - 1, -1, -1):
            if self._dear(self.pending[i][1]) and not self._waiting(self.pending[i][0]):
                key, case = self.pending.pop(i)
                self.preparers.discard(worker)
                try:
                    worker.give(key, case)
                except (BrokenPipeError, EOFError, OSError):   # died before reading it
                    self.pending.insert(i, (key, case))
                    self._drop(worker)
                return

    # ------------------------------------------------------------------------ workers
    def _start_worker(self) -> _Worker:
        worker = _Worker(self.context)
        self.workers.append(worker)
        self.report.workers_started += 1
        return worker

    def _drop(self, worker: _Worker) -> None:
        self.workers.remove(worker)
        self.preparers.discard(worker)
        worker.conn.close()
        if worker.process.is_alive():
            worker.process.kill()

    def _collect(self, worker: _Worker, ready: set) -> None:
        """Take what a busy worker sent (or its death), then give it its next task."""
        key, got = worker.key, worker.receive()
        if key.startswith(_PREPARE):
            group = self.groups[key[len(_PREPARE):]]
            group.done = True    # failed or not: the cases run here
            if got is None:
                _log.debug("worker pid=%d died preparing %s", worker.process.pid, key)
                self._drop(worker)
                return
            if got[2]:
                _log.debug("worker pid=%d failed preparing %s: %s", worker.process.pid,
                           key, got[2])
            else:
                self.report.prepared_in_workers += len(group.items)
        elif got is None:                # died while running its case
            self.finish(key, None, worker.death_message())
            self.bar.update(1)
            self._drop(worker)
            return
        else:
            if got[1] is not None:
                self.report.in_workers.append(got[0])
            self.finish(*got)
            self.bar.update(1)
        if worker.exited(ready):
            self._drop(worker)
        else:
            self._give_dear(worker)

    # ---------------------------------------------------------------------- this process
    def _run_here(self, index: int) -> None:
        """Run ``pending[index]`` in this process (its group's preparation first, if this
        process has taken it) and learn its model's cost."""
        key, case = self.pending.pop(index)
        group = self._group(key)
        if group is not None and not group.done:    # taken here: all of it now
            group.done = True
            try:
                group.task().run()
            except Exception as exc:     # the case itself reports what is wrong
                _log.debug("preparing %s here failed: %s", self.group_of[key], exc)
        start = time.perf_counter()
        result, message = _run_one(case)
        self.runs[case.model] = self.runs.get(case.model, 0) + 1
        if self.runs[case.model] >= 2:      # the first one warmed the process up
            self.warm.setdefault(case.model, []).append(time.perf_counter() - start)
            self.cost[case.model] = sum(self.warm[case.model]) / len(self.warm[case.model])
        _log.debug("ran case %s [%s] here in %.3f s", key, case.label(),
                   time.perf_counter() - start)
        self.finish(key, result, message)
        self.bar.update(1)

    # -------------------------------------------------------------------------- the loop
    def _step(self) -> None:
        """One round: idle workers get work, workers are started where they pay, then
        either what the workers sent is taken, or (nothing sent) a case runs here."""
        for worker in list(self.workers):
            if worker.key is None:
                self._give_dear(worker)
        while (len(self.workers) < self.allowed and self._left_in_dear() > _WORKER_PAYS
               and sum(self._dear(c) for _, c in self.pending) > len(self.workers)):
            self._give_dear(self._start_worker())
        here = self._next_here() if self.pending else None
        busy = [w for w in self.workers if w.key is not None]
        waits = [w.conn for w in busy] + [w.process.sentinel for w in busy]
        if here is None and not waits:     # pragma: no cover - a group left unowned
            for group in self.groups.values():
                group.done = True
            return
        ready = set(multiprocessing.connection.wait(
            waits, timeout=0 if here is not None else None))
        for worker in busy:
            if worker.conn in ready or worker.process.sentinel in ready:
                self._collect(worker, ready)
        if here is not None and not ready:
            self._run_here(here)

    def run(self) -> None:
        """Run every case (see the class's rules); the workers are stopped however it ends."""
        try:
            if self.allowed and sum(g.cost for g in self.groups.values()) > _WORKER_PAYS:
                worker = self._start_worker()     # at once: its start overlaps our work
                self.preparers.add(worker)
                self._give_prepare(worker)
            while self.pending or any(w.key is not None for w in self.workers):
                self._step()
            _stop_workers(self.workers, graceful=True)
        except BaseException as exc:
            _salvage_and_stop(self.workers, self.finish, exc)
            raise


class PoolScheduler:
    """``n_workers`` worker processes (spawned: fresh interpreters, no inherited Exudyn or
    BLAS state), each given the next case in study order when it is free (``jobs=N``).

    A worker that dies running a case fails only that case and is replaced while cases
    wait; one that dies before reading its case (the case never ran) is replaced and the
    case goes back to the front once, then fails. On an interrupt or an error here the
    results that have arrived are kept and every worker is stopped at once.

    Attributes
    ----------
    pending : list of (key, Case)
        Cases not yet given to a worker, in study order.
    workers : list of _Worker
        Live workers; ``worker.key`` is its case's key, None when idle.
    send_failures : dict
        Case key -> times a worker died before reading it.
    """

    def __init__(self, todo: dict, finish, bar, n_workers: int):
        self.finish, self.bar, self.n_workers = finish, bar, n_workers
        self.context = multiprocessing.get_context("spawn")
        self.pending: list = list(todo.items())
        self.workers: list[_Worker] = []
        self.send_failures: dict[str, int] = {}

    def _assign(self, worker: _Worker) -> None:
        """Give the worker the next case, or mark it idle."""
        worker.key = None
        if not self.pending:
            return
        key, case = self.pending.pop(0)
        try:
            worker.give(key, case)
        except (BrokenPipeError, EOFError, OSError):
            # it died before reading the case: the case never ran, so it goes back once
            self.send_failures[key] = self.send_failures.get(key, 0) + 1
            if self.send_failures[key] > 1:
                self.finish(key, None, worker.death_message())
                self.bar.update(1)
            else:
                self.pending.insert(0, (key, case))
            self._retire(worker)

    def _retire(self, worker: _Worker) -> None:
        """Drop a dead worker; start another if cases are waiting."""
        self.workers.remove(worker)
        worker.conn.close()
        if self.pending:
            replacement = _Worker(self.context)
            self.workers.append(replacement)
            self._assign(replacement)

    def _collect(self, worker: _Worker, ready: set) -> None:
        key, got = worker.key, worker.receive()
        if got is None:                # died while running its case
            message = worker.death_message()
            _log.debug("worker pid=%d died running case %s", worker.process.pid, key)
            self.finish(key, None, message)
            self.bar.update(1)
            self._retire(worker)
            return
        self.finish(*got)
        self.bar.update(1)
        if worker.exited(ready):
            self._retire(worker)
        else:
            self._assign(worker)

    def run(self) -> None:
        """Run every case; the workers are stopped however it ends."""
        try:
            for _ in range(min(self.n_workers, len(self.pending))):
                worker = _Worker(self.context)
                self.workers.append(worker)
                self._assign(worker)
            while any(w.key is not None for w in self.workers):
                busy = [w for w in self.workers if w.key is not None]
                ready = set(multiprocessing.connection.wait(
                    [w.conn for w in busy] + [w.process.sentinel for w in busy]))
                for worker in busy:
                    if worker.conn in ready or worker.process.sentinel in ready:
                        self._collect(worker, ready)
            _stop_workers(self.workers, graceful=True)
        except BaseException as exc:
            _salvage_and_stop(self.workers, self.finish, exc)  # Ctrl-C, SIGTERM, an error: now
            raise


def _salvage_and_stop(workers: list, finish, exc: BaseException) -> None:
    """After an interrupt, keep the results that already arrived; then stop every worker."""
    try:
        if isinstance(exc, KeyboardInterrupt):
            for worker in list(workers):
                try:
                    if (worker.key is not None and not worker.key.startswith(_PREPARE)
                            and worker.conn.poll(0)):
                        finish(*worker.conn.recv())
                except Exception:
                    pass
    finally:
        _stop_workers(workers, graceful=False)
