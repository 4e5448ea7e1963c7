"""The catalogue of physical effects the model can switch on, for diagnosis and calibration.

Each effect is real physics in the kernels or the breaker, set through scenario fields; here
it gets its parameters, a prior range for each, the fields that switch it on and off, and what
it does to which observables (its expected signature):

- ``breakage`` (breaker): grains crush once F_max / D^2 passes sigma_lim0 (D / D0)^(-3/m).
  Raises particle count, broken fraction, relative breakage and the fines of the PSD, and lowers
  porosity, mostly above about 8 MPa (paper: 10-15 MPa onset in the cup).
- ``wall_friction`` (force kernel, particle-wall Coulomb): the side wall carries part of the
  load (Janssen), so the bottom plate sees less than the platen (the bottom-to-platen stress
  ratio falls below 1, the effect's own mark); at a given mean stress the sample is less
  compacted: porosity and void ratio higher, axial strain lower, at all stresses.
- ``rolling_resistance`` (force kernel, PFC rrlinear, a proxy for grain angularity): grains roll
  less, so they rearrange less: higher porosity at low stress (rearrangement stage, < 8 MPa),
  smaller difference once breakage dominates.
- ``static_fatigue`` (breaker, Charles' law damage; needs breakage): strength falls with time
  under load, so grains break at lower stress: breakage measures rise earlier, most where the
  loading is slow or held; nothing without breakage.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .scenario import check_value


@dataclass(frozen=True)
class Parameter:
    """A scenario field an effect varies, with its prior range (uniform, or log-uniform)."""

    field: str  # "section.name" of the scenario schema
    low: float
    high: float
    unit: str
    log: bool = False  # sample and fit in log space (parameters spanning decades)

    @property
    def centre(self) -> float:
        return float(np.sqrt(self.low * self.high)) if self.log else 0.5 * (self.low + self.high)

    def from_unit(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if self.log:
            return np.exp(np.log(self.low) + u * (np.log(self.high) - np.log(self.low)))
        return self.low + u * (self.high - self.low)


@dataclass(frozen=True)
class Effect:
    name: str
    parameters: tuple[Parameter, ...]
    switch_on: dict = field(default_factory=dict)  # fields set whenever the effect is on
    off: dict = field(default_factory=dict)  # field values meaning "off"
    requires: tuple[str, ...] = ()  # effects that must be on for this one to act
    acts_on: str = ""  # expected signature, for reports

    def is_on(self, world) -> bool:
        return not all(_get(world, f) == v for f, v in self.off.items())

    def overrides(self, values) -> dict:
        """Scenario field values that switch the effect on at parameter ``values``."""
        out = dict(self.switch_on)
        out.update({p.field: float(v) for p, v in zip(self.parameters, np.atleast_1d(values))})
        return out


EFFECTS: dict[str, Effect] = {
    "breakage": Effect(
        "breakage",
        (Parameter("breakage.sigma_lim0_MPa", 30.0, 120.0, "MPa"), Parameter("breakage.weibull_modulus", 1.0, 6.0, "-")),
        switch_on={"breakage.enabled": True},
        off={"breakage.enabled": False},
        acts_on="particle count, broken fraction, Br, PSD fines up and porosity down, above about 8 MPa",
    ),
    "wall_friction": Effect(
        "wall_friction",
        (Parameter("contact.wall_friction", 0.0, 0.6, "-"),),
        off={"contact.wall_friction": 0.0},
        acts_on="bottom-to-platen stress ratio down; porosity and void ratio up, axial strain down, at every stress (load carried by the wall)",
    ),
    "rolling_resistance": Effect(
        "rolling_resistance",
        (Parameter("contact.rolling_friction", 0.0, 0.5, "-"),),
        off={"contact.rolling_friction": 0.0},
        acts_on="porosity up in the rearrangement stage (below about 8 MPa)",
    ),
    "static_fatigue": Effect(
        "static_fatigue",
        (Parameter("breakage.fatigue_time_s", 1e-4, 1e-1, "s", log=True),),
        off={"breakage.fatigue_time_s": 0.0},
        requires=("breakage",),
        acts_on="breakage at lower stress: particle count, broken fraction and Br up earlier",
    ),
}


def with_priors(effects: dict[str, Effect], priors: dict[str, tuple[float, float]]) -> dict[str, Effect]:
    """The catalogue with some prior ranges replaced: ``{"contact.wall_friction": (0, 0.3)}``."""
    known = {p.field for e in effects.values() for p in e.parameters}
    unknown = sorted(set(priors) - known)
    if unknown:
        raise ValueError(f"prior for {', '.join(unknown)}: not a parameter of any effect (known: {', '.join(sorted(known))})")
    out = {}
    for name, e in effects.items():
        params = []
        for p in e.parameters:
            low, high = priors.get(p.field, (p.low, p.high))
            if not high > low or (p.log and low <= 0):
                raise ValueError(f"prior for {p.field}: need low < high{' and low > 0 (log prior)' if p.log else ''}, got {low:g}:{high:g}")
            if p.field in priors:  # both ends must be values the field takes (a design runs at them)
                section, field_name = p.field.split(".")
                for end, value in (("low", low), ("high", high)):
                    check_value(section, field_name, value, f"prior for {p.field} ({low:g}:{high:g}), its {end} end")
            params.append(Parameter(p.field, float(low), float(high), p.unit, p.log))
        out[name] = Effect(e.name, tuple(params), e.switch_on, e.off, e.requires, e.acts_on)
    return out


def _get(world, dotted: str):
    section, name = dotted.split(".")
    return getattr(getattr(world, section), name)
