"""Material parameters: isotropic hyperelastic models in SI units, validated on construction.

The energy densities themselves live in `elasticity.py` as Warp functions; this module only holds
what a scene file says about a material and turns it into the Lame parameters the kernels use.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from gfem_sim.errors import MaterialError

__all__ = ["MATERIAL_MODELS", "MATERIAL_PRESETS", "Material", "lame_parameters"]

#: Material model name -> integer id used by the kernels (see `elasticity.psi_derivatives`).
MATERIAL_MODELS = {"corotated": 0, "stvk": 1, "neohookean": 2}


def lame_parameters(youngs_modulus: float, poisson_ratio: float) -> tuple[float, float]:
    """Lame parameters (mu, lambda) [Pa] of linear elasticity from E [Pa] and nu [-]."""
    mu = youngs_modulus / (2.0 * (1.0 + poisson_ratio))
    lam = youngs_modulus * poisson_ratio / ((1.0 + poisson_ratio) * (1.0 - 2.0 * poisson_ratio))
    return mu, lam


@dataclass(frozen=True)
class Material:
    """An isotropic hyperelastic material.

    model: one of `MATERIAL_MODELS` ("corotated", "stvk", "neohookean").
    youngs_modulus: E [Pa], > 0.
    poisson_ratio: nu [-], in (-1, 0.5).
    density: rho [kg/m^3], > 0.
    rayleigh_alpha: mass-proportional damping [1/s], >= 0.
    rayleigh_beta: stiffness-proportional damping [s], >= 0.
    tensile_strength: normal stress at which an edge breaks [Pa], > 0; None: no fracture.
    yield_strain: equivalent (von Mises) Hencky strain at which plastic flow starts [-], > 0;
        None: purely elastic (see plasticity.py).
    hardening: growth of the yield strain per unit accumulated plastic strain [-], >= 0.
    fracture_strain: accumulated plastic strain at which a tet's edges break (ductile
        fracture) [-], > 0; None: never. Needs yield_strain.
    friction: Coulomb coefficient mu [-] of the tissue's surface against the tools, >= 0 (0:
        frictionless); the default of the scene's tools (a tool's own `friction` overrides it).
    """

    model: str = "neohookean"
    youngs_modulus: float = 1.0e5
    poisson_ratio: float = 0.45
    density: float = 1000.0
    rayleigh_alpha: float = 0.0
    rayleigh_beta: float = 0.0
    tensile_strength: float | None = None
    yield_strain: float | None = None
    hardening: float = 0.0
    fracture_strain: float | None = None
    friction: float = 0.0

    def __post_init__(self):
        if not isinstance(self.model, str) or self.model not in MATERIAL_MODELS:
            raise MaterialError(f"material.model is {_show(self.model)}; allowed: {', '.join(MATERIAL_MODELS)}")
        _check_finite("material.youngs_modulus", self.youngs_modulus)
        _check_finite("material.poisson_ratio", self.poisson_ratio)
        _check_finite("material.density", self.density)
        if self.youngs_modulus <= 0.0:
            raise MaterialError(f"material.youngs_modulus is {self.youngs_modulus} Pa; it must be > 0")
        if not -1.0 < self.poisson_ratio < 0.5:
            raise MaterialError(f"material.poisson_ratio is {self.poisson_ratio}; it must be in (-1, 0.5)")
        if self.density <= 0.0:
            raise MaterialError(f"material.density is {self.density} kg/m^3; it must be > 0")
        for name in ("rayleigh_alpha", "rayleigh_beta"):
            value = getattr(self, name)
            _check_finite(f"material.{name}", value)
            if value < 0.0:
                raise MaterialError(f"material.{name} is {value}; it must be >= 0")
        if self.tensile_strength is not None:
            _check_finite("material.tensile_strength", self.tensile_strength)
            if self.tensile_strength <= 0.0:
                raise MaterialError(f"material.tensile_strength is {self.tensile_strength} Pa; it must be > 0")
        for name in ("yield_strain", "fracture_strain"):
            value = getattr(self, name)
            if value is not None:
                _check_finite(f"material.{name}", value)
                if value <= 0.0:
                    raise MaterialError(f"material.{name} is {value}; it must be > 0 (or absent)")
        _check_finite("material.friction", self.friction)
        if self.friction < 0.0:
            raise MaterialError(f"material.friction is {self.friction}; it must be >= 0")
        _check_finite("material.hardening", self.hardening)
        if self.hardening < 0.0:
            raise MaterialError(f"material.hardening is {self.hardening}; it must be >= 0")
        if self.fracture_strain is not None and self.yield_strain is None:
            raise MaterialError("material.fracture_strain needs material.yield_strain: only plastic flow accumulates plastic strain")
        mu, lam = lame_parameters(float(self.youngs_modulus), float(self.poisson_ratio))
        if not (math.isfinite(mu) and math.isfinite(lam)):
            raise MaterialError(
                f"material.youngs_modulus {self.youngs_modulus} Pa with material.poisson_ratio {self.poisson_ratio} "
                f"gives Lame parameters mu = {mu}, lambda = {lam} Pa; they must be finite")

    @property
    def model_id(self) -> int:
        return MATERIAL_MODELS[self.model]

    def kernel_parameters(self) -> tuple[float, float]:
        """(mu, lambda) [Pa] as the chosen energy needs them.

        Stable Neo-Hookean (Smith et al. 2018, eq. 13 without the log barrier) linearises to
        mu_lin = mu and lambda_lin = lambda - mu, so lambda is shifted by mu to match linear
        elasticity at rest; the other two models linearise to (mu, lambda) as they stand.
        """
        mu, lam = lame_parameters(self.youngs_modulus, self.poisson_ratio)
        if self.model == "neohookean":
            lam = lam + mu
        return mu, lam


def _show(value, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_finite(name: str, value) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise MaterialError(f"{name} must be a finite number, got {_show(value)}")
    try:
        finite = math.isfinite(value)
    except OverflowError:  # an int beyond the float range
        finite = False
    if not finite:
        raise MaterialError(f"{name} must be a finite number, got {_show(value)}")


#: Named materials for `gfem run --material NAME` (they replace the scene's material).
#: ductile: a modelling-clay-like solid (plasticine: E ~ 0.1-1 MPa, yield near 1 % strain, little
#: hardening); soft enough that a hand-held tool dents it at haptic forces of a few newtons.
MATERIAL_PRESETS = {
    "ductile": Material(model="neohookean", youngs_modulus=1.0e5, poisson_ratio=0.45, density=1500.0,
                        yield_strain=0.01, hardening=0.05),
}
