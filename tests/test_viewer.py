"""The 3D views in a real browser: pages written by the viewer, the report and the designs'
index.html, opened from disk in headless Chromium (Debian's, driven by Playwright) with every
network request refused; the test waits for each viewer to report its model loaded, takes a
screenshot of it and checks that the model fills the middle of the viewer, next to its PNG,
and that the console stayed free of errors. Plus what needs no browser: the GLB a viewer gets
and the page's self-containment."""

from __future__ import annotations

import io
import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from archcomplete.geometry.procedural import generate_house
from archcomplete.geometry.voxelize import VoxelGrid, voxelize_parts
from archcomplete.viewer import ModelCard, design_cards, view_glb, write_gallery
from archcomplete.viewer.page import card_for

CHROMIUM = os.environ.get("ARCHCOMPLETE_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
# as root, in a closed network: no sandbox, software WebGL, and none of Chromium's own traffic
ARGS = ["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-quic",
        "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def house64() -> VoxelGrid:
    return voxelize_parts(generate_house(0, 0)[0], 64)


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright package is not installed "
                                                                 "(pip install -e '.[dev]')")
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no Chromium at {CHROMIUM}: make test installs Debian's chromium with apt where it can; "
                    "or set ARCHCOMPLETE_CHROMIUM")
    with sync_api.sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(str(tmp_path_factory.mktemp("chromium-profile")), headless=True,
                                                   executable_path=CHROMIUM, args=ARGS)
        yield ctx
        ctx.close()


def open_page(ctx, path: Path) -> tuple[object, list, list]:
    """(page, console messages (type, text), refused requests) of ``path`` loaded from disk,
    once every viewer on it has reported its model loaded (or one failed)."""
    page = ctx.new_page()
    console, refused = [], []
    page.on("console", lambda m: console.append((m.type, m.text)))
    page.on("pageerror", lambda e: console.append(("pageerror", str(e))))

    def route(r):
        if r.request.url.startswith(("file://", "data:", "blob:")):
            return r.continue_()
        refused.append(r.request.url)
        return r.abort()
    page.route("**/*", route)
    page.goto(path.as_uri())
    page.wait_for_function("document.body.dataset.models !== undefined && (document.body.dataset.modelsFailed || "
                           "document.body.dataset.modelsLoaded === document.body.dataset.models)", timeout=120_000)
    page.wait_for_timeout(500)                                  # a frame after the last load
    return page, console, refused


def look_at_viewers(page) -> list[dict]:
    """Per viewer: what its screenshot shows (share of non-background pixels, their box as
    fractions of the viewer) and whether the PNG beside it decoded."""
    from PIL import Image

    seen = []
    viewers = page.locator("model-viewer")
    for i in range(viewers.count()):
        v = viewers.nth(i)
        assert v.get_attribute("data-loaded") == "true", v.get_attribute("alt")
        shot = v.screenshot()
        if os.environ.get("ARCHCOMPLETE_KEEP_SHOTS"):           # to look at what the test saw
            Path(os.environ["ARCHCOMPLETE_KEEP_SHOTS"], f"viewer_{i}.png").write_bytes(shot)
        img = np.asarray(Image.open(io.BytesIO(shot)).convert("RGB")).astype(int)[3:-3, 3:-3]   # inside the border
        model = np.abs(img - 255).sum(axis=2) > 30               # the background is white
        ys, xs = np.nonzero(model)
        h, w = model.shape
        png_ok = page.evaluate("(v) => { const im = v.parentElement.querySelector('img'); "
                               "return im ? im.complete && im.naturalWidth > 0 : null; }", v.element_handle())
        seen.append({"alt": v.get_attribute("alt"), "size": (w, h), "model_share": float(model.mean()),
                     "box": (xs.min() / w, ys.min() / h, xs.max() / w, ys.max() / h) if len(xs) else None,
                     "png": png_ok})
    return seen


def assert_models_drawn(seen: list[dict]) -> None:
    for s in seen:
        assert s["model_share"] > 0.03, s                        # the model is drawn, not an empty viewer
        x0, y0, x1, y1 = s["box"]
        assert x0 < 0.5 < x1 and y0 < 0.5 < y1, s               # framed in the middle of the viewer
        assert x0 > 0.02 and x1 < 0.98, s                        # and whole, not cut by its sides
        assert s["png"] is True, s


@pytest.mark.slow
def test_a_gallery_page_shows_every_model_offline(browser, house64, tmp_path):
    fine = voxelize_parts(generate_house(0, 1)[0], 256)
    cards = [card_for(house64, "procedural house 0", caption="64^3"),
             card_for(fine, "procedural house 1", caption="256^3")]
    from archcomplete.voxels.preview import write_preview

    for card, grid in zip(cards, (house64, fine)):
        write_preview(grid, tmp_path / "p.png")
        card.png = (tmp_path / "p.png").read_bytes()
    path = write_gallery(cards, tmp_path / "gallery.html", "two houses")
    page, console, refused = open_page(browser, path)
    assert page.evaluate("document.body.dataset.modelsLoaded") == "2"
    assert page.evaluate("window.__THREE__") == "183"             # the vendored bundle's three.js ran
    seen = look_at_viewers(page)
    print(json.dumps(seen, indent=1))                            # what the test saw (kept in the issue note)
    assert_models_drawn(seen)
    assert [c for c in console if c[0] in ("error", "pageerror")] == [] and refused == []
    page.close()


@pytest.mark.slow
def test_the_report_and_the_designs_index_show_their_designs(browser, house64, tmp_path):
    from archcomplete.apps.designs import write_results
    from archcomplete.evaluate.report import save_views, write_report

    other = voxelize_parts(generate_house(0, 2)[0], 64).occ
    designs = tmp_path / "designs"
    write_results([np.zeros_like(other), other], torch.zeros((2, 512), dtype=torch.long), designs,
                  "sample", {"seed": 0}, sidecar_name="samples.json")
    evaluation = tmp_path / "evaluation"
    save_views(evaluation, "sample", [house64.occ])
    save_views(evaluation, "completion", [other])
    tables = {"transformer_run": "runs/transformer", "vqgan_run": "runs/vqgan", "store": "ds.zarr",
              "samples": {"generated": 2, "empty": 0}, "completion": {}}
    paths = write_report(tables, evaluation, designs)
    assert "3 designs are shown as interactive 3D models" in paths["markdown"].read_text()
    for page_path, n in ((paths["html"], 3), (designs / "index.html", 1)):   # the empty result is left out
        page, console, refused = open_page(browser, page_path)
        assert page.evaluate("document.body.dataset.modelsLoaded") == str(n)
        seen = look_at_viewers(page)
        assert len(seen) == n
        assert_models_drawn(seen)
        assert [c for c in console if c[0] in ("error", "pageerror")] == [] and refused == []
        page.close()
    alts = [c.title for c in design_cards(evaluation / "views")]
    assert alts == ["completion_000", "sample_000"]


def test_a_view_is_y_up_flat_and_pooled_to_fit(house64):
    import trimesh

    glb, shown = view_glb(house64)
    assert shown == 64
    mesh = trimesh.load(io.BytesIO(glb), file_type="glb", force="mesh")
    nz = np.argwhere(house64.occ)
    height = (nz[:, 0].max() + 1 - nz[:, 0].min()) * 0.75
    assert np.isclose(mesh.extents[1], height)                        # Y up: the house's height along y
    assert abs(mesh.volume - house64.occ.sum() * 0.75 ** 3) < 1e-6 * house64.occ.sum()
    fine = voxelize_parts(generate_house(0, 1)[0], 256)
    glb, shown = view_glb(fine, max_triangles=2000)
    assert shown < 256
    card = card_for(fine, "h", max_triangles=2000)
    assert f"shown OR-pooled to {shown}^3" in card.caption


def test_a_page_needs_nothing_but_itself(house64, tmp_path):
    path = write_gallery([card_for(house64, "h")], tmp_path / "g.html", "one")
    text = path.read_text()
    # every src is inline; no stylesheet, script or module is fetched
    assert all(src.startswith("data:") for src in re.findall(r'\ssrc="([^"]*)"', text))
    assert "<script src" not in text and "<link" not in text
    assert text.count("<script>") == 2 and "model-viewer" in text
    empty = write_gallery([], tmp_path / "e.html", "none").read_text()
    assert "No designs with mass" in empty and "<script>" not in empty
    with pytest.raises(ValueError, match="empty grid"):
        card_for(VoxelGrid(np.zeros((64,) * 3, bool), np.zeros(3), 0.75), "empty")


def test_the_viewer_ships_with_its_licences():
    from archcomplete.viewer.page import VENDOR, VIEWER_JS

    assert 900_000 < VIEWER_JS.stat().st_size < 1_500_000
    names = {p.name for p in VENDOR.iterdir()}
    assert {"LICENSE-model-viewer", "LICENSE-three", "LICENSE-lit", "LICENSE-fflate", "LICENSE-gainmap-js",
            "README.md"} <= names
    import hashlib

    readme = (VENDOR / "README.md").read_text()
    assert hashlib.sha256(VIEWER_JS.read_bytes()).hexdigest() in readme and "4.4.0" in readme
    assert "Apache License" in (VENDOR / "LICENSE-model-viewer").read_text()
    _ = ModelCard   # the public name the report and the apps build pages from
