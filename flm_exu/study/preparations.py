"""One-off preparations of the cases (CMS: the mode bases), gathered by the models'
``preparation`` hooks into groups that share work, for the adaptive scheduler
(:class:`~flm_exu.study.scheduler.AdaptiveScheduler`).

A model module may offer two hooks (the runner calls them by name and never branches on
the model): ``preparation(params, settings)`` -> None, or a dict with the
``key`` of a one-off piece of work the case needs (CMS: its mode basis, built into the basis
cache), the ``group`` of pieces that share work (CMS: one mesh and FE import) and a rough
``cost`` [s]; ``prepare(params, settings)`` does it. The default run starts one worker at
once for them when they pay (_WORKER_PAYS of work, an idle core): it prepares whole groups,
the dearest first, and its imports are only the model's (no numba: it runs no case), while
this process runs the cases that need no preparation and takes the cheapest groups itself
when nothing else is left. A case whose group the worker has is run here once it is done
(its basis then comes from the cache in 20 ms). Measured on the paper study from empty
caches (12 bases, 6 groups), with the worker forced on a machine without an idle core (load
3.6; CPU times inflated by it): this process used 17.1 s of CPU instead of 26.4 s with one
job, the worker 13.5 s (its start and imports included), wall 31.7 against 31.0 s (no core
to gain, hence the idle-core rule). On an idle machine the expected wall time is the
larger of the two shares; `python benchmarks/bench_study.py --part cold` measures it.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..models.registry import get_model

_PREPARE = "prepare:"     # key prefix of a worker's preparation task


@dataclass
class _Group:
    """Pieces of one-off work of one model that share work, and who does them."""

    model: str
    items: dict                       # piece key -> (cost, params, settings)
    cost: float                       # estimate, the dearest piece [s]
    owner: str | None = None          # None, "here" or "worker"
    done: bool = False

    def task(self) -> "_Prepare":
        """The pieces, dearest first (a CMS basis of more modes first: fewer reuse its
        eigensolution)."""
        items = sorted(self.items.values(), key=lambda item: -item[0])
        return _Prepare(self.model, tuple((params, settings) for _, params, settings in items))


@dataclass(frozen=True)
class _Prepare:
    """A worker's task: ``prepare`` each (params, settings) of one group."""

    model: str
    items: tuple

    def label(self) -> str:
        return f"prepare {len(self.items)} for {self.model}"

    def run(self) -> None:
        model = get_model(self.model).load()
        for params, settings in self.items:
            model.prepare(params, settings)


def _preparations(todo: dict) -> tuple[dict, dict]:
    """The groups of one-off work the cases need (by the models' ``preparation`` hooks), and
    the group of each case key that needs one."""
    groups: dict[str, _Group] = {}
    group_of: dict[str, str] = {}
    for key, case in todo.items():
        entry = get_model(case.model)
        try:
            settings = entry.make_settings(case.settings_dict)
            piece = entry.load().preparation(case.params, settings)
        except Exception:          # the case fails with its own message when it runs
            continue
        if piece is None:
            continue
        gid = f"{case.model}:{piece['group']}"
        group = groups.setdefault(gid, _Group(case.model, {}, 0.0))
        group.items.setdefault(piece["key"], (float(piece["cost"]), case.params, settings))
        group.cost = max(group.cost, float(piece["cost"]))
        group_of[key] = gid
    return groups, group_of

