"""Evaluate one exported policy by the CPU protocols a GPU plan asks for, into the docs/data layout.

    python experiments/eval_export.py RUN NPZ OUT --tag u3644 [--base DIR [--base-tag u3644]]
        [--steps robust n128 heldout20 heldout200 n1000 n1000s1] [--pair STEP=PATH ...] [--dry-run]

RUN is the unpacked run directory and NPZ its export. The 128- and 1000-robot evaluations draw their
robots from RUN's env config (every protocol resets the training's slippery-floor share to 0); the
other steps use the config stored in NPZ. Each step writes one folder under OUT, named as in
`docs/data/gpu_*/README.md`, removes the large outputs that layout does not keep, and, with `--base`,
pairs the result against the same folder of BASE (at `--base-tag`) with `experiments/pair_*.py`, which
only read BASE:

- robust: the low-friction sweep (`p2p-mjx eval robustness --friction 0.1 0.15 0.2 0.3 --n 250
  --robust-duration 3.6 --seed 0`) -> `robust_friction_<tag>/`, `fell.npz` instead of the trajectories;
- n128 / n1000: `sweep.evaluate_export(RUN, NPZ, n_per_group=128 / 1000)` -> `eval_single_<tag>/` /
  `eval_single_n1000_<tag>/`, paired with `--by-turn 0 0.5 1 1.5 inf`; n1000 also printed by friction
  (`falls_by_friction.py`, the new evaluation alone);
- n1000s1: the same at seed 1 (other moves, other randomized robots) -> `eval_single_n1000_seed1_<tag>/`,
  paired as n1000: the fresh draw on which an export picked from several at seed 0 is confirmed (pair
  it with `--pair n1000s1=PATH` where BASE has no seed-1 folder);
- heldout20: `p2p-mjx sim2sim --commands experiments/commands/heldout_p2p20.json --mjx` ->
  `sim_gap_heldout20_<tag>/` (`gap.md`, `gap_summary.json`: `gap.json`'s `meta` and `comparison`);
- heldout200: `p2p-mjx sim2sim --commands experiments/commands/heldout_p2p200_s20242.json` ->
  `heldout_p2p200_s20242_<tag>/` (`sim2sim_summary.json`: `sim2sim.json` without its trace).

A step whose kept files all exist is skipped, so a run stopped halfway is continued by the same command.
`--pair STEP=PATH` pairs that step against PATH instead (the file the pairing script reads, or the
folder holding it). Every command and its output, and each step's wall-clock, also go to
OUT/eval_export_<tag>.log (the results' provenance: commit it with them or delete it). Paths under the
repository go into the commands relative to it (they run from its root), others absolute.
"""
import argparse
import dataclasses
import json
import pathlib
import shlex
import subprocess
import sys
import time

from p2p_mjx.fileio import repo_relative, write_text_atomic

ROOT = pathlib.Path(__file__).resolve().parent.parent
STEPS = ("robust", "n128", "heldout20", "heldout200", "n1000", "n1000s1")
DEFAULT_STEPS = ("robust", "n128", "heldout20", "heldout200")
TURN_BANDS = ("0", "0.5", "1", "1.5", "inf")
FOLDERS = {"robust": "robust_friction_{}", "n128": "eval_single_{}", "n1000": "eval_single_n1000_{}",
           "n1000s1": "eval_single_n1000_seed1_{}",
           "heldout20": "sim_gap_heldout20_{}", "heldout200": "heldout_p2p200_s20242_{}"}


_rel = repo_relative  # the commands run from the repository root (ROOT)


# (no `from __future__ import annotations` in this file: string annotations would make the dataclass
# look its module up in sys.modules, which a file loaded by path, as the tests do, is not in)
@dataclasses.dataclass(frozen=True)
class Step:
    name: str
    folder: str              # under OUT (FOLDERS[name] at the tag)
    commands: tuple          # argv lists, run in order
    summary: str | None      # "gap" or "sim2sim": the summary file written from the full output
    keep: tuple              # the files the layout keeps; all present = the step is done
    drop: tuple              # the commands' large outputs the layout does not keep (removed)
    pair_file: str           # what the pairing script reads in a folder ('' = the folder itself)

    def pair_commands(self, base_path: pathlib.Path, out_dir: pathlib.Path, run: str) -> list[list[str]]:
        py, base, other = sys.executable, _rel(base_path), _rel(out_dir / self.folder / self.pair_file)
        if self.name == "robust":
            return [[py, "experiments/pair_falls.py", base, other]]
        if self.name in ("n128", "n1000", "n1000s1"):
            cmds = [[py, "experiments/pair_evals.py", base, other, "--by-turn", *TURN_BANDS]]
            if self.name != "n128":
                cmds.append([py, "experiments/falls_by_friction.py", _rel(run), other])
            return cmds
        return [[py, "experiments/pair_heldout.py", base, other]]


def _eval_single(run: str, npz: str, n: int, out: pathlib.Path, seed: int = 0) -> list[str]:
    code = ("import sys; from p2p_mjx import evaluate, sweep; evaluate.write(sweep.evaluate_export(sys.argv[1], "
            f"sys.argv[2], n_per_group=int(sys.argv[3]), seed={int(seed)}), sys.argv[4])")
    return [sys.executable, "-c", code, _rel(run), _rel(npz), str(n), _rel(out)]


def plan(run: str, npz: str, out: pathlib.Path, tag: str, steps=DEFAULT_STEPS) -> list[Step]:
    """The steps, in the order asked, with their commands (nothing is run)."""
    unknown = [s for s in steps if s not in STEPS]
    if unknown:
        raise ValueError(f"--steps: unknown {unknown}; expected some of {list(STEPS)}")
    cli = [sys.executable, "-m", "p2p_mjx.cli"]
    cmd_dir, pol = "experiments/commands", _rel(npz)
    sim_out = ("sim2sim.json", "sim2sim.png")

    def make(name: str) -> Step:
        f = FOLDERS[name].format(tag)
        if name == "robust":
            return Step(name, f, (
                [*cli, "eval", "robustness", "--policy", pol, "--friction", "0.1", "0.15", "0.2", "0.3", "--n", "250",
                 "--robust-duration", "3.6", "--seed", "0", "--out", _rel(out / f)],
                [sys.executable, "experiments/pair_falls.py", _rel(out / f), "--write-fell"]),
                None, ("metrics.json", "table.md", "robustness_friction.png", "fell.npz"), ("trajectories.npz",), "")
        if name in ("n128", "n1000", "n1000s1"):
            return Step(name, f, (_eval_single(run, npz, 128 if name == "n128" else 1000, out / f,
                                                seed=1 if name == "n1000s1" else 0),), None,
                        ("metrics.json", "table.md"), (), "metrics.json")
        if name == "heldout20":
            return Step(name, f, (
                [*cli, "sim2sim", "--policy", pol, "--commands", f"{cmd_dir}/heldout_p2p20.json", "--out",
                 _rel(out / f), "--mjx"],), "gap", ("gap.md", "gap_summary.json"), ("gap.json", "gap.png", *sim_out),
                "gap_summary.json")
        return Step(name, f, (
            [*cli, "sim2sim", "--policy", pol, "--commands", f"{cmd_dir}/heldout_p2p200_s20242.json", "--out",
             _rel(out / f)],), "sim2sim", ("sim2sim_summary.json",), sim_out, "sim2sim_summary.json")

    return [make(s) for s in steps]


def write_summary(kind: str, folder: pathlib.Path) -> pathlib.Path:
    """gap: gap.json's `meta` and `comparison` -> gap_summary.json; sim2sim: sim2sim.json without its
    `trace` -> sim2sim_summary.json (what experiments/pair_heldout.py reads, without the per-step data)."""
    src = folder / ("gap.json" if kind == "gap" else "sim2sim.json")
    d = json.loads(src.read_text())
    if kind == "gap":
        missing = [k for k in ("meta", "comparison") if k not in d]
        if missing:
            raise ValueError(f"{src}: no {missing}; expected a `p2p-mjx sim2sim --mjx` gap.json")
        d, dst = {k: d[k] for k in ("meta", "comparison")}, folder / "gap_summary.json"
    else:
        if "commands" not in d:
            raise ValueError(f"{src}: no `commands`; expected a `p2p-mjx sim2sim` sim2sim.json")
        d, dst = {k: v for k, v in d.items() if k != "trace"}, folder / "sim2sim_summary.json"
    write_text_atomic(dst, json.dumps(d, indent=1))
    return dst


def drop_outputs(folder: pathlib.Path, drop) -> list[str]:
    """Remove the named large outputs from folder (nothing else); the names removed."""
    gone = [name for name in drop if (folder / name).is_file()]
    for name in gone:
        (folder / name).unlink()
    return gone


def _run(argv, log) -> int:
    _note("$ " + shlex.join(argv), log)
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    for line in p.stdout:
        sys.stdout.write(line)
        log.write(line)
    log.flush()
    return p.wait()


def _note(line: str, log) -> None:
    print(line, flush=True)
    log.write(line + "\n")
    log.flush()


def _bases(steps, overrides: dict, base: str | None, base_tag: str) -> dict:
    """step name -> the path its pairing reads; ValueError naming a missing or unusable one."""
    out = {}
    for s in steps:
        if s.name in overrides:
            p = pathlib.Path(overrides[s.name]).resolve()
            if s.pair_file and p.is_dir():
                p = p / s.pair_file
        elif base:
            p = pathlib.Path(base).resolve() / FOLDERS[s.name].format(base_tag) / s.pair_file
        else:
            continue
        ok = (p.is_dir() and any((p / f).is_file() for f in ("fell.npz", "trajectories.npz"))) if s.name == "robust" \
            else p.is_file()
        if not ok:
            want = "a robustness folder with fell.npz or trajectories.npz" if s.name == "robust" else f"a {s.pair_file}"
            raise ValueError(f"{p}: not {want} (the {s.name} step's base)")
        out[s.name] = p
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("run", help="the unpacked run directory (its config.json)")
    ap.add_argument("npz", help="its exported policy")
    ap.add_argument("out", help="the folder the results go under (e.g. docs/data/gpu_<date>/<run>)")
    ap.add_argument("--tag", required=True, help="the folders' suffix, e.g. u3644")
    ap.add_argument("--steps", nargs="+", default=list(DEFAULT_STEPS), help=f"some of {' '.join(STEPS)}")
    ap.add_argument("--base", help="pair every step against this folder's results (the same layout)")
    ap.add_argument("--base-tag", help="BASE's suffix (default: --tag)")
    ap.add_argument("--pair", action="append", default=[], metavar="STEP=PATH",
                    help="pair STEP against PATH instead of BASE's folder")
    ap.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    args = ap.parse_args(argv)
    # resolved here, written into the commands relative to the repository root they run from
    run, npz, out = (pathlib.Path(p).resolve() for p in (args.run, args.npz, args.out))
    for path, what in ((run / "config.json", "RUN/config.json"), (npz, "NPZ")):
        if not path.is_file():
            print(f"{path}: no such file (expected {what})", file=sys.stderr)
            return 2
    if args.base_tag and not args.base:
        print("--base-tag: given without --base", file=sys.stderr)
        return 2
    if any("=" not in p or not p.split("=", 1)[1] for p in args.pair):
        print(f"--pair: expected STEP=PATH, got {args.pair}", file=sys.stderr)
        return 2
    overrides = dict(p.split("=", 1) for p in args.pair)
    try:
        steps = plan(str(run), str(npz), out, args.tag, args.steps)
        stray = [s for s in overrides if s not in args.steps]
        if stray:
            raise ValueError(f"--pair: step {stray} is not among --steps {args.steps}")
        bases = _bases(steps, overrides, args.base, args.base_tag or args.tag)
    except ValueError as e:
        print(e, file=sys.stderr)
        return 2
    same = [s.name for s in steps if s.name in bases and (out / s.folder) in (bases[s.name], bases[s.name].parent)]
    if same:
        print(f"{same}: OUT's folder is the base's; pairing a result with itself would overwrite it", file=sys.stderr)
        return 2
    if args.dry_run:
        for s in steps:
            print(f"# {s.name} -> {out / s.folder}")
            for c in s.commands:
                print(shlex.join(c))
            if s.summary:
                print(f"# then {out / s.folder / s.pair_file} is written, and {', '.join(s.drop)} removed")
            for c in s.pair_commands(bases[s.name], out, str(run)) if s.name in bases else []:
                print(shlex.join(c))
        return 0
    out.mkdir(parents=True, exist_ok=True)
    with open(out / f"eval_export_{args.tag}.log", "a") as log:
        for s in steps:
            folder = out / s.folder
            if all((folder / f).is_file() for f in s.keep):
                drop_outputs(folder, s.drop)  # in case a run stopped between the summary and the removal
                _note(f"# {s.name}: {_rel(folder)} done, skipped", log)
            else:
                t0 = time.time()
                for c in s.commands:
                    if _run(c, log) != 0:
                        print(f"{s.name}: command failed; {folder} left as it is", file=sys.stderr)
                        return 1
                if s.summary:
                    write_summary(s.summary, folder)
                drop_outputs(folder, s.drop)
                _note(f"# {s.name}: {time.time() - t0:.0f} s", log)  # the step's wall-clock, kept with its outputs
            for c in s.pair_commands(bases[s.name], out, str(run)) if s.name in bases else []:
                if _run(c, log) != 0:
                    print(f"{s.name}: pairing failed", file=sys.stderr)
                    return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
