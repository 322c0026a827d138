"""Evaluate one exported policy by the CPU protocols a GPU plan asks for, into the docs/data layout.

    python experiments/eval_export.py RUN NPZ OUT --tag u3644 [--base DIR --base-tag u3644]
        [--steps robust n128 heldout20 heldout200 n1000] [--pair STEP=PATH ...] [--dry-run]

RUN is the unpacked run directory (its env config draws the robots; every protocol resets the
training's slippery-floor share to 0), NPZ its export. Each step writes one folder under OUT, named as
in `docs/data/gpu_*/README.md`, keeps only the files that layout keeps, and, with `--base`, pairs the
result against the same folder of BASE (at `--base-tag`) with `experiments/pair_*.py`:

- robust: the low-friction sweep (`p2p-mjx eval robustness --friction 0.1 0.15 0.2 0.3 --n 250
  --robust-duration 3.6 --seed 0`) -> `robust_friction_<tag>/`, `fell.npz` instead of the trajectories;
- n128 / n1000: `sweep.evaluate_export(RUN, NPZ, n_per_group=128 / 1000)` -> `eval_single_<tag>/` /
  `eval_single_n1000_<tag>/`, paired with `--by-turn 0 0.5 1 1.5 2.2` (n1000 also by friction);
- heldout20: `p2p-mjx sim2sim --commands experiments/commands/heldout_p2p20.json --mjx` ->
  `sim_gap_heldout20_<tag>/` (`gap.md`, `gap_summary.json`: `gap.json`'s `meta` and `comparison`);
- heldout200: `p2p-mjx sim2sim --commands experiments/commands/heldout_p2p200_s20242.json` ->
  `heldout_p2p200_s20242_<tag>/` (`sim2sim_summary.json`: `sim2sim.json` without its trace).

A step whose kept result already exists is skipped, so a run stopped halfway is continued by the same
command. `--pair STEP=PATH` pairs that step against PATH instead (a folder, or the file the pairing
script reads). Every command's output goes to the terminal and to OUT/eval_export_<tag>.log.
"""

import argparse
import dataclasses
import json
import pathlib
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
STEPS = ("robust", "n128", "heldout20", "heldout200", "n1000")
DEFAULT_STEPS = ("robust", "n128", "heldout20", "heldout200")
TURN_BANDS = ("0", "0.5", "1", "1.5", "2.2")


# (no `from __future__ import annotations` in this file: string annotations would make the dataclass
# look its module up in sys.modules, which a file loaded by path, as the tests do, is not in)
@dataclasses.dataclass(frozen=True)
class Step:
    name: str
    folder: str              # under OUT, and under BASE for the pairing
    commands: tuple          # argv lists, run in order
    summary: str | None      # "gap" or "sim2sim": the summary file written from the full output
    keep: tuple              # the files kept in the folder; the first one marks the step as done
    pair_file: str           # what the pairing script reads in BASE's folder ('' = the folder itself)

    def pair_commands(self, base_path: pathlib.Path, out_dir: pathlib.Path, run: str) -> list[list[str]]:
        py = sys.executable
        target = out_dir / self.folder
        other = target / self.pair_file if self.pair_file else target
        if self.name == "robust":
            return [[py, str(ROOT / "experiments/pair_falls.py"), str(base_path), str(target)]]
        if self.name in ("n128", "n1000"):
            cmds = [[py, str(ROOT / "experiments/pair_evals.py"), str(base_path), str(other), "--by-turn", *TURN_BANDS]]
            if self.name == "n1000":
                cmds.append([py, str(ROOT / "experiments/falls_by_friction.py"), run, str(other)])
            return cmds
        return [[py, str(ROOT / "experiments/pair_heldout.py"), str(base_path), str(other)]]


def _eval_single(run: str, npz: str, n: int, out: pathlib.Path) -> list[str]:
    code = ("import sys; from p2p_mjx import evaluate, sweep; "
            "evaluate.write(sweep.evaluate_export(sys.argv[1], sys.argv[2], n_per_group=int(sys.argv[3])), sys.argv[4])")
    return [sys.executable, "-c", code, run, npz, str(n), str(out)]


def plan(run: str, npz: str, out: pathlib.Path, tag: str, steps=DEFAULT_STEPS) -> list[Step]:
    """The steps, in the order asked, with their commands (nothing is run)."""
    cli = [sys.executable, "-m", "p2p_mjx.cli"]
    cmd_dir = ROOT / "experiments/commands"
    made = {
        "robust": lambda f: Step("robust", f, (
            [*cli, "eval", "robustness", "--policy", npz, "--friction", "0.1", "0.15", "0.2", "0.3", "--n", "250",
             "--robust-duration", "3.6", "--seed", "0", "--out", str(out / f)],
            [sys.executable, str(ROOT / "experiments/pair_falls.py"), str(out / f), "--write-fell"]),
            None, ("fell.npz", "metrics.json", "table.md", "robustness_friction.png"), ""),
        "n128": lambda f: Step("n128", f, (_eval_single(run, npz, 128, out / f),), None,
                               ("metrics.json", "table.md"), "metrics.json"),
        "n1000": lambda f: Step("n1000", f, (_eval_single(run, npz, 1000, out / f),), None,
                                ("metrics.json", "table.md"), "metrics.json"),
        "heldout20": lambda f: Step("heldout20", f, (
            [*cli, "sim2sim", "--policy", npz, "--commands", str(cmd_dir / "heldout_p2p20.json"), "--out",
             str(out / f), "--mjx"],), "gap", ("gap_summary.json", "gap.md"), "gap_summary.json"),
        "heldout200": lambda f: Step("heldout200", f, (
            [*cli, "sim2sim", "--policy", npz, "--commands", str(cmd_dir / "heldout_p2p200_s20242.json"), "--out",
             str(out / f)],), "sim2sim", ("sim2sim_summary.json",), "sim2sim_summary.json"),
    }
    folders = {"robust": "robust_friction_{}", "n128": "eval_single_{}", "n1000": "eval_single_n1000_{}",
               "heldout20": "sim_gap_heldout20_{}", "heldout200": "heldout_p2p200_s20242_{}"}
    unknown = [s for s in steps if s not in STEPS]
    if unknown:
        raise ValueError(f"--steps: unknown {unknown}; expected some of {list(STEPS)}")
    return [made[s](folders[s].format(tag)) for s in steps]


def write_summary(kind: str, folder: pathlib.Path) -> pathlib.Path:
    """gap: gap.json's `meta` and `comparison` -> gap_summary.json; sim2sim: sim2sim.json without its
    `trace` -> sim2sim_summary.json (what experiments/pair_heldout.py reads, without the per-step data)."""
    from p2p_mjx.fileio import write_text_atomic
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


def prune(folder: pathlib.Path, keep) -> list[str]:
    """Remove the files of folder not in keep (the layout's large or redundant outputs); their names."""
    gone = sorted(p.name for p in folder.iterdir() if p.is_file() and p.name not in keep)
    for name in gone:
        (folder / name).unlink()
    return gone


def _run(argv, log) -> int:
    print("$", " ".join(argv), flush=True)
    log.write("$ " + " ".join(argv) + "\n")
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    for line in p.stdout:
        sys.stdout.write(line)
        log.write(line)
    log.flush()
    return p.wait()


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
    # absolute: the commands run from the repository root
    run, npz, out = (pathlib.Path(p).resolve() for p in (args.run, args.npz, args.out))
    for path, what in ((run / "config.json", "RUN/config.json"), (npz, "NPZ")):
        if not path.is_file():
            print(f"{path}: no such file (expected {what})", file=sys.stderr)
            return 2
    try:
        steps = plan(str(run), str(npz), out, args.tag, args.steps)
        overrides = dict(p.split("=", 1) for p in args.pair)
    except ValueError as e:
        print(e if "--steps" in str(e) else f"--pair: expected STEP=PATH, got {args.pair}", file=sys.stderr)
        return 2
    bad = [s for s in overrides if s not in STEPS]
    if bad:
        print(f"--pair: unknown step {bad}; expected some of {list(STEPS)}", file=sys.stderr)
        return 2
    bases = {}
    for s in steps:
        if s.name in overrides:
            bases[s.name] = pathlib.Path(overrides[s.name]).resolve()
        elif args.base:
            folder = s.folder.rsplit("_", 1)[0] + "_" + (args.base_tag or args.tag)
            bases[s.name] = pathlib.Path(args.base).resolve() / folder / s.pair_file
        if s.name in bases and not bases[s.name].exists():
            print(f"{bases[s.name]}: no such file or folder (the {s.name} step's base)", file=sys.stderr)
            return 2
    if args.dry_run:
        for s in steps:
            print(f"# {s.name} -> {out / s.folder}")
            for c in s.commands:
                print(" ".join(c))
            if s.summary:
                print(f"(write {out / s.folder}/{s.keep[0]})")
            for c in s.pair_commands(bases[s.name], out, str(run)) if s.name in bases else []:
                print(" ".join(c))
        return 0
    out.mkdir(parents=True, exist_ok=True)
    with open(out / f"eval_export_{args.tag}.log", "a") as log:
        for s in steps:
            folder = out / s.folder
            if (folder / s.keep[0]).is_file():
                print(f"# {s.name}: {folder / s.keep[0]} exists, skipped", flush=True)
            else:
                t0 = time.time()
                for c in s.commands:
                    if _run(c, log) != 0:
                        print(f"{s.name}: command failed; {folder} left as it is", file=sys.stderr)
                        return 1
                if s.summary:
                    write_summary(s.summary, folder)
                prune(folder, s.keep)
                print(f"# {s.name}: {time.time() - t0:.0f} s", flush=True)
            for c in s.pair_commands(bases[s.name], out, str(run)) if s.name in bases else []:
                if _run(c, log) != 0:
                    print(f"{s.name}: pairing failed", file=sys.stderr)
                    return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
