"""Where a design came from, read from what travels with it: the JSON sidecar the
applications write beside their results, a detail result's attributes (and, through its
``source``, the design it detailed), a dataset store's house columns. Exports that carry
provenance (the IFC property set) take these properties; what cannot be found is left out,
never guessed."""

from __future__ import annotations

from pathlib import Path

from archcomplete.errors import parse_json


def provenance_of(spec: str | Path) -> dict:
    """Properties (Application, Run, Seed, Source, ...) of the design ``spec`` names, as
    ``apps.inputs.load_voxel_input`` reads it: an npz, a detail result, ``STORE.zarr#N``,
    a voxel-editor model or a house file."""
    text = str(spec)
    if "#" in text and text.split("#", 1)[0].rstrip("/").endswith(".zarr"):
        return _store_row(*text.split("#", 1))
    path = Path(text)
    if path.suffix.lower() == ".zarr" and path.is_dir():
        return _detail_result(path)
    if path.suffix.lower() == ".npz":
        return _design_file(path)
    return {"Application": "convert", "Source": text}


def recorded_source(spec: str | Path) -> str:
    """``spec`` as a detail result records its ``source``: a file's (or a store's, before
    ``#N``) absolute path. A path as typed is relative to the folder the command ran in, so
    the design's provenance was lost when the result was read from any other."""
    text = str(spec)
    store, sep, row = text.partition("#")
    if sep and store.rstrip("/").endswith(".zarr"):
        return f"{Path(store).resolve()}#{row}"
    path = Path(text)
    return str(path.resolve()) if path.exists() else text


def application_properties(app: str, params: dict, index: int) -> dict:
    """The properties of result ``index`` of an application run with ``params`` (its sidecar)."""
    props = {"Application": app, "Result": int(index)}
    for key, name in (("run", "Run"), ("vqgan_run", "VqganRun"), ("seed", "Seed"), ("top_k", "TopK"),
                      ("input", "Input"), ("a", "ParentA"), ("b", "ParentB"), ("keep", "Keep"), ("swaps", "Swaps")):
        if params.get(key) is not None:
            props[name] = params[key]
    return props


def detail_properties(meta: dict, base: dict | None = None) -> dict:
    """``base`` (the detailed design's own provenance) with the detailing on top."""
    props = dict(base or {})
    if props.get("Application"):
        props["Application"] = f"{props['Application']} + detail"
    else:
        props["Application"] = "detail"
    if meta.get("seed") is not None:
        props["DetailSeed"] = meta["seed"]
    if meta.get("upsamplers"):
        props["Upsamplers"] = ", ".join(str(u) for u in meta["upsamplers"])
    if meta.get("fusion"):
        props["Fusion"] = meta["fusion"]
    return props


def _listing(sidecar: Path, name: str) -> dict | None:
    """The data of the JSON sidecar ``sidecar`` when its ``results`` list ``name``, else None
    (no such file, unreadable, or another's)."""
    try:
        data = parse_json(sidecar.read_text())
    except (OSError, ValueError):
        return None
    if isinstance(data, dict) and isinstance(data.get("results"), list) and name in data["results"]:
        return data
    return None


def result_sidecar(path: Path) -> tuple[Path, dict] | None:
    """The sidecar beside an application's npz result that lists it (its file and data), if any."""
    for sidecar in sorted(path.parent.glob("*.json")):
        data = _listing(sidecar, path.name)
        if data is not None:
            return sidecar, data
    return None


def encode_sidecar_path(tokens: Path) -> Path:
    """Where ``encode`` records the VQGAN of the token file ``tokens``: ``NAME.npy.json``."""
    return Path(tokens).with_name(Path(tokens).name + ".json")


def write_encode_sidecar(tokens: Path, vqgan_run: str, input_spec: str, input_sha256: str,
                         vqgan_sha256: str | None = None) -> Path:
    """Record beside ``encode``'s token file which VQGAN's codes it holds (its run and checkpoint
    sha256) and what it encoded, so that a run of another VQGAN refuses it as it refuses an
    application's tokens."""
    import json

    from archcomplete.files import replacing

    path = encode_sidecar_path(tokens)
    record = {"app": "encode", "results": [Path(tokens).name], "vqgan_run": str(vqgan_run),
              "vqgan_sha256": vqgan_sha256, "input": input_spec, "input_sha256": input_sha256}
    with replacing(path, suffix=".tmp.json") as tmp:
        tmp.write_text(json.dumps(record, indent=1) + "\n")
    return path


def _encode_sidecar(tokens: Path) -> tuple[Path, dict] | None:
    """``encode``'s record of the token file ``tokens`` (its file and data), if any."""
    path = encode_sidecar_path(tokens)
    data = _listing(path, Path(tokens).name)
    return (path, data) if data is not None and data.get("app") == "encode" else None


def refuse_tokens_of_another_vqgan(tokens: Path, vqgan_run: str, whose: str, vqgan_sha256: str | None = None) -> None:
    """Refuse a token file whose sidecar (an application's, or ``encode``'s) names another VQGAN
    than ``vqgan_run`` (``whose``: what uses it): its ids index another codebook, and bred or
    decoded as they are they make noise. A sidecar that records its VQGAN's checkpoint sha256
    is judged by it, given ``vqgan_sha256`` (the same VQGAN copied elsewhere is the same; one
    trained on since, in the same place, is another); else by the run's place. A token file
    without a sidecar is taken as it is."""
    from archcomplete.errors import InputError
    from archcomplete.pretrained import run_folder

    name = Path(tokens).name
    found = _encode_sidecar(Path(tokens))
    if found is not None:
        advice = f"encode {found[1].get('input', 'its design')} again with --run {vqgan_run}"
    elif name.endswith(".tokens.npy"):
        design = name.removesuffix(".tokens.npy") + ".npz"
        found = result_sidecar(Path(tokens).with_name(design))
        advice = f"give its design {design} instead, which is encoded"
    theirs = found[1].get("vqgan_run") if found is not None else None
    if found is None or theirs is None:
        return
    their_sha = found[1].get("vqgan_sha256")
    same_place = run_folder(str(theirs), "vqgan").resolve() == run_folder(str(vqgan_run), "vqgan").resolve()
    if their_sha and vqgan_sha256:
        if their_sha == vqgan_sha256:
            return
        if same_place:
            raise InputError(tokens, f"its tokens are codes of the VQGAN {theirs} as it was when they were made "
                                     f"(checkpoint sha256 {their_sha[:12]}, {found[0].name}), and it has changed "
                                     f"since (sha256 {vqgan_sha256[:12]}), {whose}; {advice}")
    if not same_place:
        raise InputError(tokens, f"its tokens are codes of the VQGAN {theirs} ({found[0].name}), not of "
                                 f"{vqgan_run}, {whose}; {advice}")


def _design_file(path: Path) -> dict:
    """An npz result: its sidecar's parameters when a JSON beside it lists it, else the
    grid file's own ``source``."""
    found = result_sidecar(path)
    if found is not None:
        data = found[1]
        return application_properties(str(data.get("app", "")), data, data["results"].index(path.name)) | \
            {"Source": str(path)}
    props = {"Source": str(path)}
    try:
        import numpy as np

        with np.load(path, allow_pickle=False) as z:
            if "source" in z.files and str(z["source"]):
                props["Origin"] = str(z["source"])
    except Exception:   # an unreadable source member (zlib, NumPy's header): no origin to record
        pass
    return props


def _detail_result(path: Path, depth: int = 0) -> dict:
    """A detail result's provenance on top of its design's: an npz result's, or, for a
    detail of a detail (128^3 taken on to 512^3), that detail result's, and so on down."""
    try:
        attrs = parse_json((path / "zarr.json").read_text()).get("attributes", {})
    except (OSError, ValueError, AttributeError):
        return {"Source": str(path)}
    recorded = str(attrs.get("source") or "")
    source = _detailed_design(path, recorded)
    if source is not None:
        base = _design_file(source)
    elif recorded.endswith(".zarr") and Path(recorded).is_dir() and depth < 3:   # 64 -> 128 -> 256 -> 512
        base = _detail_result(Path(recorded), depth + 1)
    else:
        base = {}
    return detail_properties(attrs, base) | {"Source": str(path)}


def _detailed_design(store: Path, source: str) -> Path | None:
    """The npz a detail result was made from: where its ``source`` says, or else (its results
    folder moved, or a path recorded relative to another folder) the result beside it that
    the sidecar there lists with this detail result."""
    if not source.endswith(".npz"):
        return None
    if Path(source).is_file():
        return Path(source)
    beside = store.parent / Path(source).name
    found = result_sidecar(beside) if beside.is_file() else None
    if found is not None and store.name in [Path(str(d)).name for d in found[1].get("detailed") or []]:
        return beside
    return None


def _store_row(store: str, row: str) -> dict:
    from archcomplete.store.zarr_store import open_root

    props = {"Application": "dataset", "Store": store, "Row": row}
    try:
        i = int(row)
        root = open_root(store)
        props["Source"] = str(root["house_source"][i])
        props["SourceSha256"] = str(root["house_sha256"][i])
        props["AugmentationId"] = int(root["house_aug_id"][i])
    except (ValueError, KeyError, IndexError):
        pass
    return props
