"""The ``amm`` model as a :class:`~flm_exu.models.base.Model` (the contract).

SCAFFOLD: ``simulate`` is overridden to call the package's module-level ``simulate``
until the run is split into :meth:`build`, :meth:`run` and :meth:`validity_limits`.
"""

from __future__ import annotations

from .. import base
from .. import amm as impl


class AMM(base.Model):
    """The ``amm`` model: assumed-modes Euler-Lagrange model (numpy/scipy/numba)."""

    name = "amm"
    description = "assumed-modes Euler-Lagrange model (numpy/scipy/numba)"
    Settings = impl.AMMSettings

    def simulate(self, params, drive, t_end, settings):  # SCAFFOLD
        return impl.simulate(params, drive, t_end, settings)

    def build(self, params, drive, t_end, settings):  # SCAFFOLD
        raise NotImplementedError

    def run(self, plan):  # SCAFFOLD
        raise NotImplementedError

    def validity_limits(self, plan, result):  # SCAFFOLD
        raise NotImplementedError

    def natural_frequencies(self, params, n, settings):
        return impl.natural_frequencies(params, n, settings)

    def mode_shapes(self, params, n, settings, stations):
        return impl.mode_shapes(params, n, settings, stations)

    def memory_estimate(self, params, drive, t_end, settings):
        return impl.memory_estimate(params, drive, t_end, settings)

    def linear_plant(self, params, settings):
        from .plant import linear_plant

        return linear_plant(params, settings)
