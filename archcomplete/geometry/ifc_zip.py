"""IFC models in a zip (.ifczip), as Revit, Archicad and BIM servers export them.

buildingSMART's ifcZIP is one .ifc compressed in a zip. ifcopenshell.open can read one, but
extracts it under the name it has in the archive and with no bound on its size, so a small
hostile zip could fill the disk. Here the one .ifc member is copied out under a fixed name,
counted against the ingest's file-size limit while it is copied (the sizes a zip's directory
states are not trusted), into a temporary folder that is removed afterwards."""

from __future__ import annotations

import tempfile
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from archcomplete.errors import InputError

IFCZIP_SUFFIX = ".ifczip"
_CHUNK = 1 << 20


@contextmanager
def unzipped_ifc(path: Path, max_bytes: int) -> Iterator[tuple[Path, str]]:
    """(a temporary copy of the zip's .ifc, its name in the zip); refuses a zip that is not
    one, holds no .ifc or several, is encrypted, or whose .ifc exceeds ``max_bytes``."""
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise InputError(path, f"not a readable IFCZIP file (not a zip archive: {exc})") from None
    with archive, tempfile.TemporaryDirectory(prefix="archcomplete-ifczip-") as folder:
        member = _the_ifc(path, archive)
        target = Path(folder) / "model.ifc"          # never the archive's own name: no path leaves the folder
        copied = 0
        try:
            with archive.open(member) as source, open(target, "wb") as sink:
                while chunk := source.read(_CHUNK):
                    copied += len(chunk)
                    if copied > max_bytes:
                        raise InputError(path, f"its {member.filename} exceeds the limit of {round(max_bytes / 2**20, 2):g} MiB "
                                               "unzipped")
                    sink.write(chunk)
        except (RuntimeError, zipfile.BadZipFile, EOFError, OSError) as exc:   # encrypted, damaged or cut
            reason = "encrypted (password-protected)" if "encrypted" in str(exc) else f"damaged ({exc})"
            raise InputError(path, f"its {member.filename} cannot be unzipped: {reason}") from None
        yield target, member.filename


def _the_ifc(path: Path, archive: zipfile.ZipFile) -> zipfile.ZipInfo:
    """The one .ifc in the archive."""
    files = [info for info in archive.infolist() if not info.is_dir()]
    ifcs = [info for info in files if Path(info.filename).suffix.lower() == ".ifc"]
    if len(ifcs) > 1:
        names = ", ".join(info.filename for info in ifcs[:4]) + (" ..." if len(ifcs) > 4 else "")
        raise InputError(path, f"the zip holds {len(ifcs)} IFC files ({names}): unzip it and give one")
    if not ifcs:
        held = ", ".join(info.filename for info in files[:4]) or "nothing"
        raise InputError(path, f"the zip holds no .ifc file (it holds {held})")
    return ifcs[0]

