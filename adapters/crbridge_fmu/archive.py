"""Opening an FMU file: checks, safe extraction into a cache folder (once), FMI version, binaries.

An FMU is a ZIP archive with ``modelDescription.xml`` at its root and the compiled model under
``binaries/<platform>/``. :func:`prepare` accepts an ``.fmu`` file or an already extracted folder and
returns the folder. Extraction is content-addressed (SHA-256 of the file) and atomic, so several
processes opening the same FMU share one folder and a half-written folder is never used.
"""

from __future__ import annotations

import os
import shutil
import stat
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from crbridge.errors import FMUError
from crbridge.hashing import sha256_file

__all__ = ["FMUFolder", "binary_path", "default_cache_dir", "prepare", "read_interface_attributes"]

_MARKER = ".crbridge-extracted"
_BUILD_HINT = (
    "if this is one of crbridge's bundled FMUs, run `crbridge fmus build` to compile it for this machine"
)


@dataclass(frozen=True)
class FMUFolder:
    """An extracted FMU.

    Attributes
    ----------
    path
        The folder holding ``modelDescription.xml``.
    source
        What the user passed (the ``.fmu`` file or the folder), for messages.
    fmi_version
        Major FMI version (2 or 3).
    """

    path: Path
    source: Path
    fmi_version: int


def default_cache_dir() -> Path:
    """Extraction folder: ``$CRBRIDGE_FMU_EXTRACT_DIR``, else ``<tmp>/crbridge-fmu-<user>``."""
    env = os.environ.get("CRBRIDGE_FMU_EXTRACT_DIR")
    if env:
        return Path(env)
    user = str(os.getuid()) if hasattr(os, "getuid") else os.environ.get("USERNAME", "user")
    return Path(tempfile.gettempdir()) / f"crbridge-fmu-{user}"


def _fail(msg: str, file: Path, **ctx: object) -> FMUError:
    return FMUError(msg, adapter="fmu", file=file, **ctx)


def _check_members(zf: zipfile.ZipFile, file: Path) -> list[str]:
    """Refuse entries that would land outside the extraction folder (or are links)."""
    names = []
    for info in zf.infolist():
        name = info.filename
        pure = PurePosixPath(name)
        bad = (
            "\\" in name
            or name.startswith("/")
            or (len(name) > 1 and name[1] == ":")
            or ".." in pure.parts
            or stat.S_ISLNK(info.external_attr >> 16)
        )
        if bad:
            msg = (
                f"FMU {file} contains the entry {name!r} that would escape the extraction folder "
                "(absolute path, '..', backslash, drive letter or symbolic link); refusing to extract it"
            )
            raise _fail(msg, file, key=name)
        names.append(name)
    return names


def _fmi_version(md_file: Path, source: Path) -> int:
    try:
        root = ET.parse(md_file).getroot()
    except ET.ParseError as exc:
        msg = f"modelDescription.xml of FMU {source} is not valid XML: {exc}"
        raise _fail(msg, source, key="modelDescription.xml") from exc
    version = root.get("fmiVersion")
    if version == "2.0":
        return 2
    if version is not None and version.startswith("3."):
        return 3
    msg = (
        f"FMU {source} declares fmiVersion={version!r}; crbridge supports FMI 2.0 and FMI 3.x "
        "(export the model again as FMI 2.0 or 3.0)"
    )
    raise _fail(msg, source, key="fmiVersion", value=version, expected="2.0 or 3.x")


def prepare(ref: str | os.PathLike[str], extract_dir: str | os.PathLike[str] | None = None) -> FMUFolder:
    """Check an FMU file (or folder) and return its extracted folder.

    Parameters
    ----------
    ref
        Path of an ``.fmu`` file or of a folder with an extracted FMU.
    extract_dir
        Parent folder for the extraction (default :func:`default_cache_dir`); the FMU goes into the
        sub-folder named by its SHA-256 and is extracted only once.

    Raises
    ------
    FMUError
        Missing file, not a ZIP archive, no ``modelDescription.xml``, unsafe entries, unsupported FMI version.
    """
    source = Path(ref)
    if source.is_dir():
        md = source / "modelDescription.xml"
        if not md.is_file():
            msg = f"folder {source} is not an extracted FMU: it has no modelDescription.xml"
            raise _fail(msg, source, key="modelDescription.xml")
        return FMUFolder(source.resolve(), source, _fmi_version(md, source))
    if not source.exists():
        msg = f"FMU file {source} does not exist"
        raise _fail(msg, source)
    if not zipfile.is_zipfile(source):
        msg = f"{source} is not an FMU: it is not a ZIP archive (an FMU is a ZIP with modelDescription.xml)"
        raise _fail(msg, source)
    try:
        with zipfile.ZipFile(source) as zf:
            names = _check_members(zf, source)
            if "modelDescription.xml" not in names:
                msg = f"FMU {source} has no modelDescription.xml at the top level of the archive"
                raise _fail(msg, source, key="modelDescription.xml")
            base = Path(extract_dir) if extract_dir is not None else default_cache_dir()
            target = base / sha256_file(source)[:24]
            if not (target / _MARKER).is_file():
                base.mkdir(parents=True, exist_ok=True)
                tmp = Path(tempfile.mkdtemp(prefix=".partial-", dir=base))
                try:
                    zf.extractall(tmp)
                    (tmp / _MARKER).write_text(str(source.resolve()))
                    try:
                        tmp.rename(target)
                    except OSError:
                        # another process won the race (or a stale folder without marker exists)
                        if not (target / _MARKER).is_file():
                            shutil.rmtree(target, ignore_errors=True)
                            tmp.rename(target)
                finally:
                    shutil.rmtree(tmp, ignore_errors=True)
    except zipfile.BadZipFile as exc:
        msg = f"{source} is not a readable FMU (corrupt ZIP archive: {exc})"
        raise _fail(msg, source) from exc
    return FMUFolder(target, source, _fmi_version(target / "modelDescription.xml", source))


def binary_path(folder: FMUFolder, model_identifier: str) -> Path:
    """Path of the shared library for this platform; :class:`FMUError` (with a build hint) if absent."""
    import fmpy

    platform = fmpy.platform if folder.fmi_version == 2 else fmpy.platform_tuple
    lib = folder.path / "binaries" / platform / (model_identifier + fmpy.sharedLibraryExtension)
    if not lib.is_file():
        bins = folder.path / "binaries"
        found = sorted(p.name for p in bins.iterdir() if p.is_dir()) if bins.is_dir() else []
        have = f"it has binaries for {', '.join(found)}" if found else "it has no binaries at all"
        msg = (
            f"FMU {folder.source} has no binary for this platform ({platform}): expected "
            f"binaries/{platform}/{lib.name}; {have}. {_BUILD_HINT}"
        )
        raise _fail(msg, folder.source, key=f"binaries/{platform}", expected=str(lib))
    return lib


def read_interface_attributes(folder: FMUFolder) -> dict[str, dict[str, bool | str]]:
    """Capability attributes of each interface read from the XML (fmpy does not map all of them).

    Returns ``{"me": {...}, "cs": {...}}`` (only the interfaces present) with keys
    ``modelIdentifier``, ``canGetAndSetFMUState``, ``canSerializeFMUState``,
    ``providesDirectionalDerivatives``, ``canHandleVariableCommunicationStepSize``,
    ``needsExecutionTool``. FMI 2.0 spells some of them differently
    (``canGetAndSetFMUstate``, ``providesDirectionalDerivative``); both spellings are read.
    """
    root = ET.parse(folder.path / "modelDescription.xml").getroot()
    out: dict[str, dict[str, bool | str]] = {}

    def flag(el: ET.Element, *names: str) -> bool:
        return any(el.get(n) in {"true", "1"} for n in names)

    for tag, key in (("ModelExchange", "me"), ("CoSimulation", "cs")):
        el = root.find(tag)
        if el is None:
            continue
        out[key] = {
            "modelIdentifier": el.get("modelIdentifier", ""),
            "canGetAndSetFMUState": flag(el, "canGetAndSetFMUstate", "canGetAndSetFMUState"),
            "canSerializeFMUState": flag(el, "canSerializeFMUstate", "canSerializeFMUState"),
            "providesDirectionalDerivatives": flag(
                el, "providesDirectionalDerivative", "providesDirectionalDerivatives"
            ),
            "canHandleVariableCommunicationStepSize": flag(el, "canHandleVariableCommunicationStepSize"),
            "needsExecutionTool": flag(el, "needsExecutionTool"),
        }
    return out
