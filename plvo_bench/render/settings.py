"""The one place that resolves how a scenario is rendered on this machine: Mitsuba variant ->
integrator -> denoiser mode, into a frozen :class:`RenderSettings` that the render job, the
renderer and the benchmarks are handed (instead of each resolving it again)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ..scenario import ConditionSpec, RenderSpec
from .denoise import effective_mode
from .portable import JitTarget, apply_jit_target
from .variant import RenderError, VariantChoice, select_variant


@dataclass(frozen=True)
class RenderSettings:
    variant: VariantChoice
    integrator: str  # "plvo" or "mitsuba", resolved from render.integrator and the variant
    jit: JitTarget | None = None  # what the JIT compiles for (render.portable), recorded with the renders

    @property
    def portable(self) -> bool:
        return bool(self.jit and self.jit.portable)

    def condition(self, cond: ConditionSpec) -> ConditionSpec:
        """``cond`` with the denoiser mode this integrator can give it (``aux`` needs plvo_path)."""
        return dataclasses.replace(cond, denoiser=effective_mode(cond.denoiser, self.integrator))


def resolve_render_settings(render: RenderSpec) -> RenderSettings:
    """Variant (``auto``: the best that works here), the JIT target (``render.portable``), then the
    integrator the variant supports."""
    variant = select_variant(render.variant)
    jit = apply_jit_target(bool(render.portable), variant.name)
    return RenderSettings(variant, resolve_integrator(render.integrator, variant), jit)


def resolve_integrator(requested: str, variant: VariantChoice) -> str:
    """``auto`` -> ``plvo`` on JIT variants, ``mitsuba`` on scalar ones (see integrator.py)."""
    if requested == "auto":
        return "mitsuba" if variant.name.startswith("scalar") else "plvo"
    if requested == "plvo" and variant.name.startswith("scalar"):
        raise RenderError(
            "render.integrator = 'plvo' needs a JIT variant (llvm_ad_rgb or cuda_ad_rgb); "
            f"{variant.name} is active: use 'mitsuba' or install libLLVM >= 16"
        )
    return requested
