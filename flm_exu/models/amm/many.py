"""Many AMM runs in one call (:func:`simulate_many`, behind
:func:`flm_exu.simulate_many`): the roots of every case's mode shapes (its run's and its
truncation companion's) are polished together (:func:`flm_exu.models.beam_modes.
presolve_roots`, one lock-step Brent over all brackets), every case is built, the open-loop
torque runs from
rest on the compiled RK4 are then integrated together, in one parallel numba call per group
of cases that share a kernel signature (the time grid, the number of coordinates and of
modes: :func:`_group_key`), and each case is finished as :meth:`~flm_exu.models.base.Model.
simulate` finishes it (the result assembled, the step refined if its residual asks for it,
the checks with their companions, the timings).

Bit for bit: the lock-step Brent is scipy's ``brentq`` arithmetic on the one-point
determinant's values; the batched kernel (:func:`~flm_exu.models.amm.kernels._integrate_smooth_many`)
calls the single run's compiled loop on each case's own rows, and everything after it is
the single run's code. Other cases (friction, a joint spring's stick/slip path,
Feedback, prescribed motions, the adaptive integrator, arms) run their own integration, as
in :func:`flm_exu.simulate`.
"""

from __future__ import annotations

import time

import numpy as np

from ... import _oneoff
from ...checks.validity import finalize
from ...initial import check_initial
from ..beam_modes import BeamProblem, forget_presolved, presolve_roots
from .integrators import TorqueSamples
from .kernels import _integrate_smooth_many
from .stepping import _rk4_steps

__all__ = ["simulate_many"]


def _batchable(plan, plan_type: type) -> bool:
    """Whether the plan (a single link's is a ``plan_type``, the model's AMMPlan) starts
    with the compiled smooth RK4 from rest (the default path: an open-loop torque, no
    friction)."""
    return (isinstance(plan, plan_type) and plan.settings.integrator == "rk4"
            and plan.drive_plan.kind == "torque" and plan.initial is None
            and plan.params.friction_torque == 0.0 and plan.step is not None)


def _group_key(plan) -> tuple:
    """Cases that can share one batched call: the same grid (knots, outputs, torque table:
    the same arrays, or equal ones) and the same numbers of coordinates and modes."""
    knots, out_index, u_a, slope = plan.drive_plan.grid
    system = plan.system
    return (knots.tobytes(), out_index.tobytes(), u_a.tobytes(), slope.tobytes(),
            system.n_coordinates, system.mass.shape[0])


def _integrate_group(plans: list) -> tuple[list, float]:
    """The smooth RK4 of every plan in ``plans`` (one group) in one parallel call: each
    plan's :class:`~flm_exu.models.amm.integrators.TorqueSamples`, as
    :func:`~flm_exu.models.amm.integrators._open_loop_samples` gives them, and the one-off
    time [s] (the batched kernel's compilation or cache load) the call took."""
    from .system import initial_vector

    knots, out_index, u_a, slope = plans[0].drive_plan.grid
    first = plans[0].system
    nq, n = first.n_coordinates, first.mass.shape[0]
    m, n_out, count = 2 * nq + 2, len(out_index), len(plans)
    arrays = [p.system.kernel_arrays for p in plans]
    stacked = [np.ascontiguousarray(np.stack([a[j] for a in arrays]), dtype=float)
               for j in range(7)]
    y0 = np.stack([initial_vector(p.system, None)[0] for p in plans])
    steps_h = np.array([p.step for p in plans], dtype=float)
    Y, u = np.zeros((count, n_out, m)), np.zeros((count, n_out))
    filled = np.zeros(count, dtype=np.int64)
    status, steps = np.zeros(count, dtype=np.int64), np.zeros(count, dtype=np.int64)
    one_off = _oneoff.mark()
    _integrate_smooth_many(y0, knots, out_index, u_a, slope, steps_h, *stacked, Y, u,
                           np.zeros((count, 4, m)), np.zeros((count, m)),
                           np.zeros((count, nq)), np.zeros((count, n)), filled, status,
                           steps)
    setup = _oneoff.mark() - one_off
    samples = []
    for i, plan in enumerate(plans):
        rows = int(filled[i])
        # a copy per case: a result must not hold the whole group's array alive
        stats = {"integrator": "rk4", "step": plan.step, "steps": int(steps[i]),
                 "events": 0}
        samples.append(TorqueSamples(Y[i, :rows].copy(), u[i, :rows].copy(),
                                     np.zeros(rows, dtype=bool), None, None, int(status[i]),
                                     stats))
    return samples, setup


#: the states of one batched call are held at once: at most this many bytes of them
_CHUNK_BYTES = 32 * 2**20

#: a batched call runs (on numba's threads) only for this much RK4 work or more [steps x
#: state size², ~4 ns each on one core: ~80 ms]; below it each case integrates on its own.
#: Measured on the paper sweep (benchmarks/bench_many.py, 2 cores at load 7-8, blocks of 10
#: cases): the threads' start and OpenMP's spin after the call cost more CPU than the 5 % of
#: a case its kernel takes (CPU 2.0-2.6 s with the call, 1.9 s without, 2.3 s for the loop)
_PARALLEL_WORK = 2e7


def _work(plan) -> float:
    """The RK4 work of a plan's run [steps x state size²]."""
    m = 2 * plan.system.n_coordinates + 2
    return _rk4_steps(plan.drive_plan.grid[0], plan.step) * m * m


def _finish(model, i: int, plans: dict, out: list, own, setup, failed) -> None:
    """Case ``i``: run (its first integration done, or not), finalize, its timings."""
    plan = plans.pop(i)
    start, one_off = time.perf_counter(), _oneoff.mark()
    try:
        result = model.run(plan)
        result = finalize(result, model.validity_limits(plan, result))
    except Exception as exc:
        failed(i, exc)
        return
    finally:
        del plan
    spent = _oneoff.mark() - one_off
    result.wall_time = float(own[i] + time.perf_counter() - start - spent)
    result.setup_time = float(setup[i] + spent)
    out[i] = result


def simulate_many(model, cases: list, t_end: float, settings, precheck=None,
                  stop_on_error: bool = False, plan_type: type = type(None)) -> list:
    """The AMM's :meth:`~flm_exu.models.base.Model.simulate_many`: for each ``(params,
    drive)`` in ``cases`` the result :meth:`~flm_exu.models.base.Model.simulate` gives
    (from rest), or the exception it raises (at once with ``stop_on_error``).
    ``plan_type``: the model's single-link plan class (AMMPlan; not imported here, which
    the model module imports).

    ``wall_time`` of each result is its own build and finish plus its share of its group's
    batched integration (the group's time over its cases); ``setup_time`` its one-off
    costs (the batched kernel's compilation goes to the group's first case).
    """
    count = len(cases)
    out: list = [None] * count
    plans: dict[int, object] = {}
    own = np.zeros(count)            # [s] each case's own time so far (one-off costs apart)
    setup = np.zeros(count)          # [s] its one-off costs

    def failed(i: int, exc: Exception) -> None:
        if stop_on_error:
            raise exc
        out[i] = exc
        plans.pop(i, None)

    # 0. the mode shapes' roots of every case (its run's and its truncation companion's)
    #    polished together (beam_modes.presolve_roots: the same roots, bit for bit)
    start = time.perf_counter()
    presolved = presolve_roots(_mode_problems(cases, settings))
    share = (time.perf_counter() - start) / count
    own += share
    try:
        _simulate_all(model, cases, t_end, settings, precheck, failed, plans, out, own,
                      setup, plan_type)
    finally:
        forget_presolved(presolved)
    return out


def _mode_problems(cases: list, settings) -> list:
    """(BeamProblem, n) of each single-link case's run and, with the truncation check, of
    its companion (what their builds will solve); none for an arm or bad parameters (their
    own build says what is wrong)."""
    from ...params import LinkParams
    from .checks import _truncation_modes
    from .drives import kind_of
    from .system import resolve_shapes

    pairs = []
    for params, drive in cases:
        try:
            if not isinstance(params, LinkParams):
                continue
            shapes = resolve_shapes(settings, kind_of(drive) == "prescribed")
            problem = BeamProblem.from_params(params, root=shapes)
        except Exception:
            continue
        pairs.append((problem, settings.n_modes))
        if settings.max_truncation_error is not None:
            pairs.append((problem, _truncation_modes(settings.n_modes)))
    return pairs


def _simulate_all(model, cases, t_end, settings, precheck, failed, plans, out, own,
                  setup, plan_type) -> None:
    """Steps 1 and 2 of :func:`simulate_many`."""
    # 1. build every case (the refusals of a case come before any solver runs)
    for i, (params, drive) in enumerate(cases):
        start, one_off = time.perf_counter(), _oneoff.mark()
        try:
            if precheck is not None:
                precheck(params, drive)
            check_initial(None, params, drive, getattr(settings, "max_deflection", None))
            plans[i] = model.build(params, drive, t_end, settings)
        except Exception as exc:   # one case stops no other (errors="collect")
            failed(i, exc)
        spent = _oneoff.mark() - one_off
        setup[i] += spent
        own[i] += time.perf_counter() - start - spent
    # 2. per group (and chunk) of the default path: one parallel call, then each case of it
    #    finished as Model.simulate does; then the cases that integrate on their own
    groups: dict[tuple, list[int]] = {}
    for i, plan in plans.items():
        if _batchable(plan, plan_type):
            groups.setdefault(_group_key(plan), []).append(i)
    order = []
    for members in groups.values():
        m = 2 * plans[members[0]].system.n_coordinates + 2
        per_case = 8 * m * len(plans[members[0]].drive_plan.grid[1])
        size = max(1, _CHUNK_BYTES // per_case)    # the states held at once stay bounded
        order += [members[k:k + size] for k in range(0, len(members), size)]
    batched = {i for chunk in order for i in chunk}
    order += [[i] for i in sorted(plans) if i not in batched]
    for chunk in order:
        if chunk[0] in batched and sum(_work(plans[i]) for i in chunk) >= _PARALLEL_WORK:
            start = time.perf_counter()
            try:
                samples, one_off = _integrate_group([plans[i] for i in chunk])
            except Exception:  # pragma: no cover - then each case integrates on its own
                samples, one_off = [None] * len(chunk), 0.0
            share = (time.perf_counter() - start - one_off) / len(chunk)
            for i, sample in zip(chunk, samples):
                plans[i].presolved = sample
                own[i] += share
            setup[chunk[0]] += one_off
        for i in chunk:
            _finish(model, i, plans, out, own, setup, failed)
