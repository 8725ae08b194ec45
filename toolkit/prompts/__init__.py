"""Prompts from observations: qualitative descriptors and sandboxed Jinja templates."""

from toolkit.prompts.renderer import TEMPLATES, Rendered, Renderer, load_renderer

__all__ = ["TEMPLATES", "Rendered", "Renderer", "load_renderer"]
