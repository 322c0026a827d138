"""Keep a packed run that a later session is to continue: commit it to experiments/checkpoints/.

Ignored files (runs/, a device call's hand-back folder) do not survive into the next session's fresh
checkout, so the run a GPU plan continues must be a committed file (experiments/checkpoints/README.md).
This checks a handed-back packed run (`run.tgz.*` or `keep<i>.tgz.*`, its pieces in order), writes it as
`<dest>/<name>_u<update>.tgz` (atomically) and removes the checkpoint it replaces (at most one lives
there; the old one stays in git history):

    python experiments/keep_checkpoint.py FILES_AT/keep2.tgz.aa --name hold
    git add -A experiments/checkpoints  # then update its README: name, size, sha256, how it was trained
"""
from __future__ import annotations

import argparse
import hashlib
import io
import os
import pathlib
import sys
import tarfile

DEST = pathlib.Path(__file__).resolve().parent / "checkpoints"


class BadArchive(ValueError):
    pass


def packed_update(blob: bytes, label: str) -> int:
    """The update of a packed run's one checkpoint, or BadArchive naming `label`."""
    try:
        with tarfile.open(fileobj=io.BytesIO(blob), mode="r:gz") as t:
            names = t.getnames()
    except (tarfile.TarError, OSError, EOFError) as e:
        raise BadArchive(f"{label}: not a gzip tar archive ({e})") from None
    tops = {n.split("/", 1)[0] for n in names}
    if len(tops) != 1:
        raise BadArchive(f"{label}: expected one run folder, found {sorted(tops)}")
    top = tops.pop()
    if f"{top}/config.json" not in names:
        raise BadArchive(f"{label}: {top}/config.json missing (not a packed run)")
    updates = {n.split("/")[2] for n in names if n.startswith(f"{top}/checkpoints/") and n.count("/") >= 2}
    if len(updates) != 1 or not next(iter(updates)).isdigit():
        raise BadArchive(f"{label}: expected one checkpoint {top}/checkpoints/<update>/, found {sorted(updates)}")
    return int(updates.pop())


def keep(pieces, name: str, dest: pathlib.Path = DEST, replace: bool = True) -> pathlib.Path:
    if not name or "/" in name or name.startswith("."):
        raise BadArchive(f"--name {name!r}: expected a plain file-name stem")
    blob = b"".join(pathlib.Path(p).read_bytes() for p in pieces)
    update = packed_update(blob, " + ".join(str(p) for p in pieces))
    dest.mkdir(parents=True, exist_ok=True)
    out = dest / f"{name}_u{update}.tgz"
    tmp = out.with_suffix(".tgz.part")
    tmp.write_bytes(blob)
    os.replace(tmp, out)
    if replace:
        for old in dest.glob("*.tgz"):
            if old != out:
                old.unlink()
                print(f"removed {old} (it stays in git history)")
    print(f"wrote {out}: {len(blob) / 1e6:.1f} MB, sha256 {hashlib.sha256(blob).hexdigest()}")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("pieces", nargs="+", help="the packed run's pieces, in order (run.tgz.aa run.tgz.ab ...)")
    p.add_argument("--name", required=True, help="file-name stem: writes <name>_u<update>.tgz")
    p.add_argument("--dest", type=pathlib.Path, default=DEST, help="default: experiments/checkpoints/")
    p.add_argument("--keep_others", action="store_true", help="do not remove the checkpoints already there")
    a = p.parse_args(argv)
    try:
        keep(a.pieces, a.name, a.dest, replace=not a.keep_others)
    except (BadArchive, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
