"""The particle-filter variants, each one declaration (paper section IV, docs/design.md section 3).

A variant is a small declarative strategy — how it proposes (noise on the input, on the state,
or a force state) and how it weights (the position likelihood, plus the F/T likelihood for FSPF
and the constraint-distance factor for PJPF). One compiled step (:mod:`csfilter._kernels`)
interprets the flags; for every declared variant and contact model it also compiles a
specialisation with the flags fixed as constants (the compiler then drops the other variants'
branches and vectorises the loop), and the dispatcher that chooses among them is generated from
this table (``_kernels.move_dispatch_source``). Adding a filter is adding its declaration here.

A variant registered with :func:`register` after the kernels were built (a plug-in, a test)
runs through the same compiled step on its general path — the same arithmetic, with a branch
per flag and particle — so it needs no compilation of its own; declared in :data:`VARIANTS`, it
gets its specialisation.

This module is data only (no numba): the parameter schema validates filter names against it.
"""

from __future__ import annotations

from dataclasses import dataclass

from ._types import Names

__all__ = ["DEFAULT_FILTERS", "FILTER_NAMES", "NAMES", "PAPER_FILTERS", "VARIANTS", "WALL_MODES", "Variant", "register"]

WALL_MODES = ("known", "estimated")


@dataclass(frozen=True)
class Variant:
    """How a filter proposes and weights: flags the compiled step reads, in any combination it can run
    (one source of the applied force, and state noise alone: both use the same normals).

    ``specialised``: the wall modes (``known``, ``estimated``) for which the kernel compiles this
    variant a loop of its own — each a compilation every first start pays for; in the others it
    runs the general loop (the same results). Worth it where the loop is light, so that the
    general loop's branches would cost a large share of a step.
    """

    name: str
    label: str
    description: str
    input_noise: bool = False  # ε on the applied force (eq. 10)
    state_noise: bool = False  # η on (x, v) after the transition (eq. 10)
    projection: bool = False  # weight by distance to the contact constraint
    force_state: bool = False  # applied force is a state, u⁺ = u + w (eq. 12), F/T observes it
    specialised: tuple[str, ...] = WALL_MODES

    def __post_init__(self) -> None:
        problems = []
        if not self.name.isidentifier() or self.name != self.name.lower():
            problems.append(f"name {self.name!r} must be a lower-case identifier")
        if self.input_noise and self.force_state:
            problems.append("input_noise and force_state both set the applied force: choose one")
        if self.state_noise and (self.input_noise or self.force_state):
            problems.append(
                "state_noise uses both normals of a particle's step; it cannot be combined with "
                "input_noise or force_state"
            )
        if not set(self.specialised) <= set(WALL_MODES):
            problems.append(f"specialised must be drawn from {', '.join(WALL_MODES)}, got {self.specialised!r}")
        if problems:
            raise ValueError(f"variant {self.name!r}: " + "; ".join(problems))

    @property
    def flags(self) -> tuple[bool, bool, bool, bool]:
        """(input_noise, state_noise, projection, force_state): what the compiled step reads."""
        return self.input_noise, self.state_noise, self.projection, self.force_state

    @property
    def noise_dims(self) -> int:
        """Normal draws per particle and step."""
        return 2 if self.state_noise else (1 if self.input_noise or self.force_state else 0)


VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant(
            "sir",
            "SIR",
            "Sampling-importance-resampling with a deterministic transition: the particles differ only "
            "by their initial spread.",
        ),
        Variant(
            "nipf",
            "NIPF",
            "Noisy-input PF: Gaussian noise on the applied force; every particle obeys the contact model.",
            input_noise=True,
        ),
        Variant(
            "nspf",
            "NSPF",
            "Noisy-state PF: Gaussian noise on position and velocity after each step; it absorbs model "
            "error but can push particles through the wall.",
            state_noise=True,
            specialised=("known",),  # its state-noise arithmetic dominates the loop
        ),
        Variant(
            "pjpf",
            "PJPF",
            "Projected PF: NSPF plus a weight exp(-d²/2w²) on each particle's distance d to the contact constraint.",
            state_noise=True,
            projection=True,
            specialised=("known",),
        ),
        Variant(
            "fspf",
            "FSPF",
            "Force-state PF: the applied force is a state with a random walk, and the F/T reading is its observation.",
            force_state=True,
        ),
    )
}
"""Every variant, in the order of their random-stream keys (:func:`csfilter._streams.filter_key`):
append, never reorder, or every result of the later ones changes."""

PAPER_FILTERS: tuple[str, ...] = ("sir", "nipf", "nspf", "pjpf", "fspf")
"""The paper's five filters, in the paper's order: what :mod:`csfilter.paper` runs and judges (its
claims, figures and pinned outputs). A variant declared or registered later does not join them."""

DEFAULT_FILTERS: tuple[str, ...] = PAPER_FILTERS
"""The filters a run config runs when it names none (``RunConfig.filters``)."""

FILTER_NAMES: tuple[str, ...] = PAPER_FILTERS
"""The built-in five (:data:`PAPER_FILTERS`); every registered name is :data:`NAMES`."""


NAMES = Names(VARIANTS)
"""Every registered variant's name (the filter names a run config accepts)."""


def register(variant: Variant) -> Variant:
    """Add ``variant`` (a plug-in's or a test's) to :data:`VARIANTS`; it gets the next stream key.

    Registering the same declaration again is a no-op; another declaration under a taken name is
    refused (a result must never depend on which module registered first).
    """
    have = VARIANTS.get(variant.name)
    if have is not None and have != variant:
        raise ValueError(f"a different variant is already registered as {variant.name!r}")
    VARIANTS[variant.name] = variant
    return variant
