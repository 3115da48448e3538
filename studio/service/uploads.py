"""Uploads into the session store: the limits, the safe unzip of a zipped bundle, where its bundle is.

A zip is refused (:class:`UploadError`, nothing written) when it could write outside its folder (absolute
paths, ``..``, symbolic links), is encrypted, ambiguous (duplicate names) or too large once unpacked
(:class:`UploadTooLarge`: zip bombs). ``.bag`` / ``.mcap`` recordings are imported by
:mod:`studio.io.recordings`.
"""


from __future__ import annotations

import os
import re
import stat
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from studio.service.ids import UploadError, UploadTooLarge


# -- uploads ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class UploadLimits:
    """Limits on an upload: its size, what a zip may unpack to (bytes), and how many entries it may hold."""

    max_upload_bytes: int = 2 * 1024 ** 3
    max_unpacked_bytes: int = 8 * 1024 ** 3
    max_entries: int = 100_000


RECORDING_SUFFIXES = (".bag", ".mcap")


def _entry_parts(name: str) -> list[str]:
    """The path components of a zip entry name; raises :class:`UploadError` for names that could escape."""
    if "\x00" in name:
        raise UploadError(f"archive entry {name!r}: contains a NUL byte; the archive is corrupt")
    norm = name.replace("\\", "/")
    if norm.startswith("/") or re.match(r"^[A-Za-z]:", norm):
        raise UploadError(f"archive entry {name!r}: absolute paths are not allowed; zip the bundle folder with "
                          "relative paths")
    parts = [p for p in PurePosixPath(norm).parts if p not in ("", ".")]
    if ".." in parts:
        raise UploadError(f"archive entry {name!r}: '..' would write outside the session folder; refused")
    return parts


def safe_unzip(archive: str | os.PathLike | BinaryIO, dest: Path, limits: UploadLimits = UploadLimits()) -> int:
    """Unpack a zip archive into the folder ``dest`` (created), refusing anything unsafe.

    Refused (:class:`UploadError`, nothing useful left in ``dest``): not a zip, encrypted entries, absolute
    paths, ``..`` components, symbolic links, duplicate names, more than ``limits.max_entries`` entries;
    :class:`UploadTooLarge` when the declared or the actually decompressed size passes
    ``limits.max_unpacked_bytes`` (zip bombs). ``__MACOSX/`` and ``.DS_Store`` entries are skipped.
    Returns the number of bytes written.
    """
    dest = Path(dest)
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError, ValueError) as e:
        raise UploadError(f"the upload is not a readable zip archive ({e}); zip the bundle folder, or upload a "
                          ".bag / .mcap recording") from None
    with zf:
        plan = _entries(zf.infolist(), limits)
        dest.mkdir(parents=True, exist_ok=True)
        root = dest.resolve()
        written = 0
        for info, parts in plan:
            target = root.joinpath(*parts)
            if root not in target.parents:
                raise UploadError(f"archive entry {info.filename!r}: would land outside the session folder; refused")
            written = _unpack_entry(zf, info, target, written, limits)
        return written


def _entries(infos: list[zipfile.ZipInfo], limits: UploadLimits) -> list[tuple[zipfile.ZipInfo, list[str]]]:
    """The entries to unpack with their path parts (macOS litter skipped), after every check that needs no
    unpacking: the entry count, links, encryption, duplicates and the declared unpacked size."""
    if len(infos) > limits.max_entries:
        raise UploadTooLarge(f"the archive holds {len(infos)} entries, more than the limit {limits.max_entries}")
    plan: list[tuple[zipfile.ZipInfo, list[str]]] = []
    seen: set[str] = set()
    declared = 0
    for info in infos:
        parts = _entry_parts(info.filename)
        mode = info.external_attr >> 16
        if stat.S_ISLNK(mode):
            raise UploadError(f"archive entry {info.filename!r}: symbolic links are not allowed; zip real files")
        if info.flag_bits & 0x1:
            raise UploadError(f"archive entry {info.filename!r}: is encrypted; upload an archive without a password")
        if not parts or parts[0] == "__MACOSX" or parts[-1] == ".DS_Store":
            continue
        key = "/".join(parts)
        if key in seen:
            raise UploadError(f"archive entry {info.filename!r}: appears twice; the archive is ambiguous")
        seen.add(key)
        declared += max(0, int(info.file_size))
        plan.append((info, parts))
    if declared > limits.max_unpacked_bytes:
        raise UploadTooLarge(f"the archive unpacks to {declared} bytes, more than the limit "
                             f"{limits.max_unpacked_bytes}")
    return plan


def _unpack_entry(zf: zipfile.ZipFile, info: zipfile.ZipInfo, target: Path, written: int,
                  limits: UploadLimits) -> int:
    """Unpack one entry to ``target`` (a new file, or a folder); returns the bytes written so far in all,
    counting the actually decompressed bytes against ``limits.max_unpacked_bytes`` (zip bombs)."""
    try:
        if info.is_dir():
            target.mkdir(parents=True, exist_ok=True)
            return written
        target.parent.mkdir(parents=True, exist_ok=True)
        with zf.open(info) as src, open(target, "xb") as out:
            while True:
                chunk = src.read(1 << 20)
                if not chunk:
                    return written
                written += len(chunk)
                if written > limits.max_unpacked_bytes:
                    raise UploadTooLarge(f"the archive unpacks to more than the limit "
                                         f"{limits.max_unpacked_bytes} bytes")
                out.write(chunk)
    except FileExistsError:
        raise UploadError(f"archive entry {info.filename!r}: clashes with another entry (a file and a folder "
                          "of the same name)") from None
    except (zipfile.BadZipFile, zlib.error, EOFError) as e:
        raise UploadError(f"archive entry {info.filename!r}: cannot be decompressed ({e}); the archive is "
                          "corrupt") from None
    except NotImplementedError as e:
        raise UploadError(f"archive entry {info.filename!r}: {e}; re-zip with the standard 'deflate' "
                          "compression") from None
    except OSError as e:  # a name too long for the file system, a full disk, ...
        raise UploadError(f"archive entry {info.filename!r}: cannot be written ({e.strerror or e})") from None


def _find_bundle_root(folder: Path) -> Path:
    """The folder holding ``meta.json``: ``folder`` itself, or its single sub-folder (a zipped folder)."""
    if (folder / "meta.json").is_file() or (folder / "metadata.yaml").is_file():
        return folder
    subs = [p for p in folder.iterdir() if p.is_dir()]
    files = [p for p in folder.iterdir() if p.is_file()]
    if len(subs) == 1 and not files and ((subs[0] / "meta.json").is_file() or (subs[0] / "metadata.yaml").is_file()):
        return subs[0]
    raise UploadError("the archive holds no bundle: put meta.json, color/ and depth/ at the top of the zip (or "
                      "inside one folder); see README, 'Demonstration bundle'")


def _id_from_filename(filename: str) -> str:
    stem = Path(filename or "upload").name
    for suf in (".zip", ".bag", ".mcap"):
        if stem.lower().endswith(suf):
            stem = stem[: -len(suf)]
    stem = re.sub(r"[^A-Za-z0-9_-]+", "-", stem).strip("-_")[:48]
    return stem or "upload"

