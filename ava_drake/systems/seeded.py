"""A LeafSystem whose randomness is drawn from a seed kept as a numeric parameter of its Context."""

from __future__ import annotations

from pydrake.systems.framework import BasicVector, Context, LeafSystem


class SeededSystem(LeafSystem):
    """Base of the seeded sources (disturbances, sensor noise): one built diagram flies any seed.

    The seed (a whole number >= 0) is a numeric parameter of the Context, the construction's by
    default; :meth:`set_seed` changes it in a Context, :meth:`seed` reads it. The subclass draws
    from :meth:`seed` of the Context it is evaluated in, so its outputs are a pure function of
    (seed, time, inputs).
    """

    def _declare_seed(self, seed: int, what: str) -> None:
        self._seed_what = what
        self._seed_index = self.DeclareNumericParameter(BasicVector([float(seed)]))

    def set_seed(self, context: Context, seed: int) -> None:
        """Use ``seed`` in ``context`` (this system's own, or a diagram's root Context)."""
        if int(seed) != seed or seed < 0:
            raise ValueError(f"{self._seed_what} seed {seed!r}: a seed must be a whole number >= 0")
        ctx = self.GetMyMutableContextFromRoot(context)
        ctx.get_mutable_numeric_parameter(self._seed_index).SetAtIndex(0, float(seed))

    def seed(self, context: Context) -> int:
        """The seed used in this system's own ``context``."""
        return int(context.get_numeric_parameter(self._seed_index).GetAtIndex(0))
