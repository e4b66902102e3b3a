"""What ``pip install`` gives a user: the wheel holds every file of the package the repository
tracks (the shipped weights and their cards, the schemas, the viewer's scripts among them),
and, installed on its own, samples with the shipped models from any folder. The rest of the
suite runs on the editable install, which reads those files from the checkout, so a pattern
missing from ``[tool.setuptools.package-data]`` would show only here."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _tracked(folder: str) -> set[str]:
    try:
        out = subprocess.run(["git", "ls-files", folder], cwd=REPO, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("needs the git checkout (a clean clone, as CI has)")
    return {line for line in out.splitlines() if line}


@pytest.mark.slow
def test_the_wheel_holds_the_package_and_samples_with_the_shipped_models_on_its_own(tmp_path):
    import shutil

    source = tmp_path / "source"   # the tracked files only, as a clean clone has them; the build's
    for name in sorted(_tracked("archcomplete") | {"pyproject.toml", "README.md", "LICENSE"}):   # build/ goes there
        (source / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, source / name)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(tmp_path / "dist"), str(source)], check=True, capture_output=True, timeout=300)
    (wheel,) = (tmp_path / "dist").glob("archcomplete-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        entry = next(z.read(n).decode() for n in names if n.endswith(".dist-info/entry_points.txt"))
    missing = sorted(_tracked("archcomplete") - names)
    assert not missing, f"the wheel lacks {len(missing)} tracked files: {missing[:10]}"
    assert "archcomplete = archcomplete.cli:main" in entry
    for model in ("vqgan", "transformer", "upsampler1", "upsampler2", "upsampler3"):
        assert {f"archcomplete/pretrained/{model}/checkpoint.pt", f"archcomplete/pretrained/{model}/card.json"} <= names

    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
                   check=True, capture_output=True, timeout=300)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}   # ahead of the editable install's path entry
    code = ("import archcomplete, sys; print(archcomplete.__file__); from archcomplete.cli import main; "
            "sys.argv = ['archcomplete', 'sample', '--n', '1', '--out', 'designs']; main()")
    res = subprocess.run([sys.executable, "-c", code], cwd=elsewhere, env=env, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.splitlines()[0] == str(site / "archcomplete" / "__init__.py")
    assert "wrote 1 sample result to designs" in res.stdout
    assert {"sample_000.npz", "sample_000.glb", "samples.json", "index.html"} <= {p.name for p in
                                                                                (elsewhere / "designs").iterdir()}
    res = subprocess.run([sys.executable, "-m", "archcomplete", "--version"], cwd=elsewhere, env=env,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip(), res.stdout + res.stderr
