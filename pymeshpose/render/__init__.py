"""CPU rendering of posed meshes: RGB, depth, instance ids and BOP-style masks."""

from pymeshpose.render.rasterize import (
    MAX_ORIGIN,
    MAX_PIXELS,
    MAX_SIDE,
    Masks,
    RenderObject,
    Rendering,
    render,
    render_masks,
)

__all__ = ["MAX_ORIGIN", "MAX_PIXELS", "MAX_SIDE", "Masks", "RenderObject", "Rendering", "render", "render_masks"]
