"""Drop what no GPU job reads from the mujoco and mujoco-mjx wheels a GPU call carries, so the call fits.

The device tool copies the tracked tree and the carried paths, 64 MiB in all. With the committed
checkpoint (~13 MB), the shipped policy and `docs/data/`, the tracked tree is ~35 MB, and the wheels
that `../shared/bench/gpu_wheels.sh` fetches are ~35 MB. Two parts of them are never read by `import
mujoco`, `import mujoco.mjx` or our code: in mujoco-mjx (7.3 MB), `mujoco/mjx/test_data/`
(meshes and models of its own tests) and `*_test.py`; in mujoco (26.7 MB), `mujoco/experimental/`
(15.8 MB: the Studio viewer and its imgui/implot bindings, imported only by themselves and by an
explicit `mujoco.experimental` import). This rewrites each `mujoco_mjx-*.whl` and `mujoco-*.whl` in
the folder without them (its RECORD listing only what is left; written atomically, in place) and
prints the sizes:

    python experiments/slim_wheels.py .whl
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import zipfile


def dropped(name: str) -> bool:
    """A wheel member nothing but mujoco-mjx's own tests or mujoco's experimental viewer reads."""
    return "/mjx/test_data/" in name or name.endswith("_test.py") or name.startswith("mujoco/experimental/")


def slim(wheel: pathlib.Path) -> tuple[int, int]:
    """Rewrite `wheel` without its `dropped` members; (bytes before, bytes after). Idempotent."""
    before = wheel.stat().st_size
    try:
        src = zipfile.ZipFile(wheel)
    except zipfile.BadZipFile as e:
        raise ValueError(f"{wheel}: not a wheel (zip archive): {e}") from None
    with src:
        names = src.namelist()
        if not any(dropped(n) for n in names):
            return before, before
        records = [n for n in names if n.endswith(".dist-info/RECORD")]
        if len(records) != 1:
            raise ValueError(f"{wheel}: expected one *.dist-info/RECORD, found {records}")
        tmp = wheel.with_name(wheel.name + ".part")
        try:
            with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as out:
                for info in src.infolist():
                    if dropped(info.filename):
                        continue
                    data = src.read(info)
                    if info.filename == records[0]:  # RECORD lines are "path,hash,size"
                        lines = data.decode().splitlines(keepends=True)
                        data = "".join(ln for ln in lines if not dropped(ln.split(",", 1)[0])).encode()
                    out.writestr(info, data, compress_type=zipfile.ZIP_DEFLATED)
        except (zipfile.BadZipFile, UnicodeDecodeError) as e:  # a damaged member: leave the wheel as it was
            tmp.unlink(missing_ok=True)
            raise ValueError(f"{wheel}: cannot be rewritten: {e}") from None
    os.replace(tmp, wheel)
    return before, wheel.stat().st_size


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=pathlib.Path, help="the wheel folder a GPU call carries (.whl)")
    args = ap.parse_args(argv)
    wheels = sorted([*args.folder.glob("mujoco_mjx-*.whl"), *args.folder.glob("mujoco-*.whl")])
    if not wheels:
        print(f"{args.folder}: no mujoco_mjx-*.whl or mujoco-*.whl (fetch them with gpu_wheels.sh first)",
              file=sys.stderr)
        return 1
    try:
        for w in wheels:
            before, after = slim(w)
            print(f"{w.name}: {before / 1e6:.2f} MB -> {after / 1e6:.2f} MB")
    except ValueError as e:
        print(e, file=sys.stderr)
        return 1
    total = sum(p.stat().st_size for p in args.folder.glob("*.whl"))
    print(f"{args.folder}: {total / 1e6:.1f} MB of wheels")
    return 0


if __name__ == "__main__":
    sys.exit(main())
