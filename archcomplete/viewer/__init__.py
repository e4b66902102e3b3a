"""Interactive 3D views of designs in pages that open from disk: each design as a GLB inside a
``<model-viewer>`` (vendored with its licences in ``vendor/``), orbit and zoom, next to its PNG
preview. No CDN, no network at view time: the viewer's code and every model are in the page."""

from archcomplete.viewer.page import (
    GALLERY_LIMIT,
    ModelCard,
    design_cards,
    embed_gallery,
    gallery_page,
    view_glb,
    write_gallery,
)

__all__ = ["GALLERY_LIMIT", "ModelCard", "design_cards", "embed_gallery", "gallery_page", "view_glb", "write_gallery"]
