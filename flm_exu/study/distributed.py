"""Running the cases on a Dask distributed cluster (``run_cases(..., scheduler=ADDRESS)``)."""

from __future__ import annotations

import logging
import time
from contextlib import contextmanager

from .cases import _run_one
from .errors import SchedulerLost, StudyError


def _run_dask(todo, finish, bar, address, connect_timeout, worker_timeout) -> None:
    from dask.distributed import Client, as_completed

    try:
        client = Client(address, timeout=connect_timeout)
    except Exception as exc:    # refused, timed out, malformed address: all the same to a user
        raise StudyError(f"cannot connect to the Dask scheduler at {address!r} within "
                         f"{connect_timeout:g} s ({type(exc).__name__}: {exc}); is it running "
                         "and is the address right?") from None
    try:
        try:
            client.wait_for_workers(1, timeout=worker_timeout)
        except (TimeoutError, OSError) as exc:
            raise StudyError(f"the Dask scheduler at {address!r} has no worker (waited "
                             f"{worker_timeout:g} s); start one with `dask worker {address}`"
                             ) from exc
        futures = {client.submit(_run_one, case, pure=False): key for key, case in todo.items()}
        done = 0
        try:
            # a lost scheduler is said once, below: not as distributed's tracebacks
            with _quiet_distributed():
                for future in as_completed(futures):
                    try:
                        result, message = future.result()
                    except Exception as exc:   # e.g. KilledWorker: the case fails, not the study
                        if _scheduler_lost(client, exc):
                            raise SchedulerLost(
                                f"the Dask scheduler at {address!r} was lost at "
                                f"{time.strftime('%H:%M:%S')}, after {done} of {len(futures)} "
                                f"cases ({type(exc).__name__}); the finished ones are cached: "
                                f"run again to compute the rest") from None
                        result, message = None, f"Dask: {type(exc).__name__}: {exc}"
                    finish(futures[future], result, message)
                    done += 1
                    bar.update(1)
        except BaseException:
            with _quiet_distributed():
                try:
                    client.cancel(list(futures))
                except Exception:   # noqa: BLE001 - the scheduler may be gone
                    pass
            raise
    finally:
        with _quiet_distributed():
            client.close(timeout=2)



@contextmanager
def _quiet_distributed():
    """distributed's loggers say nothing below CRITICAL for the duration (a lost scheduler
    printed 86 lines of connection tracebacks)."""
    # distributed's configuration gives its sub-loggers levels of their own
    names = [name for name in list(logging.root.manager.loggerDict)
             if name.split(".")[0] in ("distributed", "tornado", "asyncio")]
    loggers = [logging.getLogger(name) for name in {"distributed", "tornado", "asyncio",
                                                     *names}]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for logger, level in zip(loggers, levels):
            logger.setLevel(level)


def _scheduler_lost(client, exc: BaseException) -> bool:
    """Whether a future's error means the scheduler is gone, not that its case failed."""
    if "scheduler-connection-lost" in str(exc) or "connection-lost" in repr(exc):
        return True
    if type(exc).__name__ in ("FutureCancelledError", "CancelledError"):
        return getattr(client, "status", "running") != "running"
    return False

