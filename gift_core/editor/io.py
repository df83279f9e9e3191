"""Content hashes shared by the editor's training and the goal cache."""

from __future__ import annotations

import functools
import hashlib
import json
from importlib import metadata
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parent.parent   # gift_core/


@functools.cache
def code_digest(*parts: str, root: Path = PACKAGE_ROOT) -> str:
    """sha256 of the .py files under root/<part> (a file or a folder) by relative path; read once per process."""
    digest = hashlib.sha256()
    for part in parts:
        target = Path(root) / part
        files = sorted(target.rglob("*.py")) if target.is_dir() else [target]
        if not files or not all(f.is_file() for f in files):
            raise FileNotFoundError(f"no source files at {target}")
        for path in files:
            digest.update(str(path.relative_to(root)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def versions(*distributions: str) -> dict[str, str | None]:
    """Installed version of each distribution (None where it is not installed)."""
    found = {}
    for name in distributions:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = None
    return found


def file_sha256(path: Path) -> str:
    """sha256 of a file's content; a .safetensors file's header is hashed with sorted keys, because
    safetensors writes its metadata in hash-map order (the same tensors saved twice differ in bytes)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        if Path(path).suffix == ".safetensors" and (header := _safetensors_header(handle, Path(path))) is not None:
            digest.update(json.dumps(header, sort_keys=True).encode())
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _safetensors_header(handle, path: Path) -> dict | None:
    """The parsed header, the handle left at the tensor data; None (handle rewound) if it is not one."""
    size = int.from_bytes(handle.read(8), "little")
    try:
        if 8 + size > path.stat().st_size:
            raise ValueError("header longer than the file")
        return json.loads(handle.read(size))
    except ValueError:
        handle.seek(0)
        return None


def folder_sha256(folder: Path) -> str:
    """Hash of every file's relative path and content under folder (a local model's identity)."""
    folder = Path(folder)
    digest = hashlib.sha256()
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        digest.update(str(path.relative_to(folder)).encode())
        digest.update(file_sha256(path).encode())
    return digest.hexdigest()
