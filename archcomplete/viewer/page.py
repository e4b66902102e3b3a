"""Galleries of designs as interactive 3D models, each beside its PNG preview, in one HTML page
that opens from disk.

Why inline everything: Chromium refuses module scripts and ``fetch`` of files from a
``file://`` page, so the viewer (model-viewer's UMD bundle, a classic script) is inlined once
per page and every model is a ``data:`` URL of its GLB. A model is the design's exact voxel
surface with coplanar faces merged (``voxels/merged_mesh.py``), Y up as glTF wants, without
normals so the viewer shades it flat; a design too large for a page (over ``max_triangles``)
is shown OR-pooled by 2 until it fits, and its caption says so.

The page reports its state for tests and tools: ``<body data-models="N" data-models-loaded="K">``
and, per viewer, ``data-loaded="true"`` or ``data-failed="true"`` (with a console error).
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from archcomplete.errors import OptionError
from archcomplete.files import write_text_atomic
from archcomplete.geometry.voxelize import VoxelGrid

VENDOR = Path(__file__).resolve().parent / "vendor"
VIEWER_JS = VENDOR / "model-viewer-umd.min.js"
MAX_TRIANGLES = 300_000
COLOUR = (150, 136, 116, 255)          # base colour of the models, sRGB

STYLE = """
.gallery{display:flex;flex-direction:column;gap:18px}
.card{border:1px solid #ccd;border-radius:6px;padding:10px}
.card h3{margin:0 0 6px 0;font-size:1em}
.card .pair{display:flex;gap:10px;align-items:flex-start;flex-wrap:wrap}
.card img{width:480px;max-width:100%;border:1px solid #eee}
.card model-viewer{width:480px;height:360px;background:#fff;border:1px solid #eee}
.card p{margin:6px 0 0 0;color:#556;font-size:.9em}
"""

STATUS_JS = """
(function () {
  var views = document.querySelectorAll('model-viewer');
  var loaded = 0, failed = 0;
  document.body.dataset.models = String(views.length);
  document.body.dataset.modelsLoaded = '0';
  views.forEach(function (v) {
    function done() {
      if (v.dataset.loaded) return;
      v.dataset.loaded = 'true';
      document.body.dataset.modelsLoaded = String(++loaded);
    }
    v.addEventListener('load', done);
    v.addEventListener('error', function () {
      v.dataset.failed = 'true';
      document.body.dataset.modelsFailed = String(++failed);
      console.error('model failed to load: ' + v.getAttribute('alt'));
    });
    if (v.loaded) done();
  });
})();
"""


@dataclass
class ModelCard:
    """One design on a page: its title, GLB, PNG preview (optional) and a caption."""

    title: str
    glb: bytes
    png: bytes | None = None
    caption: str = ""


def view_glb(grid: VoxelGrid, max_triangles: int = MAX_TRIANGLES) -> tuple[bytes, int]:
    """(GLB bytes, the resolution shown) of ``grid`` for a viewer: metres from the design
    cube's corner, Y up, flat-shaded; pooled by 2 until its surface has at most
    ``max_triangles`` triangles (never below 64^3)."""
    import trimesh

    from archcomplete.geometry import raster
    from archcomplete.geometry.units import Z_UP_TO_Y_UP
    from archcomplete.voxels.merged_mesh import merged_voxel_mesh

    occ, pitch = np.asarray(grid.occ, bool), float(grid.pitch_m)
    if not occ.any():
        raise OptionError("an empty grid has no surface to view")
    while True:
        verts, faces = merged_voxel_mesh(occ)
        if len(faces) <= max_triangles or occ.shape[0] <= 64 or occ.shape[0] % 2:
            break
        occ, pitch = raster.or_pool(np.ascontiguousarray(occ), 2), pitch * 2
    v = verts * pitch
    y_up = trimesh.transform_points(v, Z_UP_TO_Y_UP)   # glTF: Y up, -Z forward (as apps/export.py writes .glb)
    mesh = trimesh.Trimesh(y_up, faces, process=False)
    mesh.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
        baseColorFactor=list(COLOUR), metallicFactor=0.0, roughnessFactor=0.9))
    return mesh.export(file_type="glb", include_normals=False), int(occ.shape[0])


def card_for(grid: VoxelGrid, title: str, png: bytes | str | Path | None = None, caption: str = "",
             max_triangles: int = MAX_TRIANGLES) -> ModelCard:
    """A card of ``grid``: its GLB (see ``view_glb``), the PNG (bytes or a file) and a caption
    that names the grid and, when the view is pooled, the resolution shown."""
    glb, shown = view_glb(grid, max_triangles)
    note = f"{grid.resolution}^3 at {grid.pitch_m:g} m, {int(np.count_nonzero(grid.occ))} mass voxels"
    if shown != grid.resolution:
        note += f"; shown OR-pooled to {shown}^3 to fit the page"
    if isinstance(png, (str, Path)):
        png = Path(png).read_bytes() if Path(png).is_file() else None
    return ModelCard(title, glb, png, f"{caption}; {note}" if caption else note)


def _card_html(card: ModelCard) -> str:
    src = "data:model/gltf-binary;base64," + base64.b64encode(card.glb).decode()
    title = html.escape(card.title)
    img = (f'<img alt="{title} preview" src="data:image/png;base64,{base64.b64encode(card.png).decode()}">'
           if card.png else "")
    return (f'<div class="card"><h3>{title}</h3><div class="pair">{img}'
            f'<model-viewer alt="{title}" src="{src}" camera-controls loading="eager" interaction-prompt="none" '
            f'camera-orbit="-35deg 65deg auto" shadow-intensity="0.6" exposure="0.75">'
            f'<div slot="progress-bar"></div></model-viewer></div>'
            f'<p>{html.escape(card.caption)}</p></div>')


def gallery_section(cards: list[ModelCard], heading: str = "Designs in 3D", intro: str = "") -> str:
    """The cards as an HTML fragment (with the viewer's style, not its script)."""
    intro_html = f"<p>{html.escape(intro)}</p>" if intro else ""
    return (f"<style>{STYLE}</style><h2>{html.escape(heading)}</h2>{intro_html}"
            f'<div class="gallery">{"".join(_card_html(c) for c in cards)}</div>')


def viewer_scripts() -> str:
    """The viewer's code and the status script, to go at the end of ``<body>``."""
    js = VIEWER_JS.read_text(encoding="utf-8").replace("</script", "<\\/script")
    return f"<script>{js}</script><script>{STATUS_JS}</script>"


def embed_gallery(page: str, cards: list[ModelCard], heading: str = "Designs in 3D", intro: str = "") -> str:
    """``page`` (a whole HTML document) with the gallery and the viewer added before ``</body>``;
    unchanged when there are no cards."""
    if not cards:
        return page
    head, sep, tail = page.rpartition("</body>")
    if not sep:
        raise ValueError("the page has no </body> to put the gallery before")
    # one join, not a chain of +: a report's page with its GLBs runs to ~100 MB, and each + copied
    # it whole (4 s against 0.7 s on a 95 MB page with a non-ASCII character in it)
    return "".join((head, gallery_section(cards, heading, intro), viewer_scripts(), sep, tail))


def gallery_page(cards: list[ModelCard], title: str, intro: str = "") -> str:
    """A whole page of cards."""
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#223}</style></head>"
            f"<body><h1>{html.escape(title)}</h1></body></html>\n")
    if not cards:
        return page.replace("</body>", "<p>No designs with mass to show.</p></body>")
    return embed_gallery(page, cards, "Designs", intro)


def write_gallery(cards: list[ModelCard], path: str | Path, title: str, intro: str = "") -> Path:
    """Write the page whole or not at all."""
    return write_text_atomic(path, gallery_page(cards, title, intro))


GALLERY_LIMIT = 64   # cards on one page: each carries its GLB (up to a few MB), and a browser opens ~100 MB


def design_cards(folder: str | Path, max_triangles: int = MAX_TRIANGLES, limit: int | None = None) -> list[ModelCard]:
    """Cards of the designs in a results folder: every grid file (``NAME.npz``) and detail
    result (``NAME.zarr``) with mass, each beside ``NAME.png`` when there is one, in name order;
    with ``limit``, the first ``limit`` of them."""
    from archcomplete.errors import InputError
    from archcomplete.store.detail import read_detail
    from archcomplete.voxels.npz import load_grid

    folder = Path(folder)
    cards = []
    for path in sorted(folder.glob("*.npz")) + sorted(folder.glob("*.zarr")):
        if path.name.startswith("."):
            continue
        try:
            grid = load_grid(path) if path.suffix == ".npz" else read_detail(path)
        except InputError:
            continue                                   # not a design (a store, a foreign file)
        if not grid.occ.any():
            continue
        kind = "detailed design" if path.suffix == ".zarr" else "design"
        cards.append(card_for(grid, path.stem, path.with_suffix(".png"), f"{kind} {path.name}", max_triangles))
        if limit is not None and len(cards) >= limit:
            break
    return cards
