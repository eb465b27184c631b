"""Differentiable PBR rendering: BRDF, lights, shading, tonemapping, previews."""
