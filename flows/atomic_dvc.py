"""`dvc` with its YAML files (dvc.lock) written in one rename: `python flows/atomic_dvc.py ARGS` is `dvc ARGS`.

DVC 3.67 rewrites dvc.lock in place (`open(path, "w+")`, then the dump), so a kill in that window leaves it
truncated and the next `dvc repro` fails validating it. Here DVC's YAML dump goes through gift_core.atomic's
write_file (temp file, fsync, rename) instead, for files on the local filesystem: a kill leaves the last complete
lock, and a reader never sees half of one. The pipeline's `dvc repro` runs through this (flows/dvc_tasks.py).
"""

from __future__ import annotations

import sys
from pathlib import Path

if __name__ == "__main__":   # run as a file, from any working directory: the project first on the path, not flows/
    sys.path[0] = str(Path(__file__).resolve().parent.parent)

from dvc.utils.serialize import _common, _yaml  # noqa: E402

from gift_core.atomic import write_file  # noqa: E402

_dump_in_place = _common._dump_data


def _dump_atomically(path, data, dumper, fs=None, **dumper_args):
    if fs is not None and getattr(fs, "protocol", None) != "local":
        return _dump_in_place(path, data, dumper, fs=fs, **dumper_args)

    def dump(tmp) -> None:
        with open(tmp, "w", encoding="utf-8") as stream:
            dumper(data, stream, **dumper_args)

    write_file(path, dump)


# every dump goes through this function, called by its module's global name: modify_yaml's from _common,
# dump_yaml's from _yaml (its own import of the name)
_common._dump_data = _yaml._dump_data = _dump_atomically

if __name__ == "__main__":
    from dvc.cli import main

    sys.exit(main(sys.argv[1:]))
