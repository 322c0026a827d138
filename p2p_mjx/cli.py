"""`p2p-mjx` command line: one subcommand per job; each module registers its own arguments.

Errors the user can fix (bad files, bad config keys, bad policies) end with one line `error: ...`
and exit code 2; anything else is a bug and keeps its traceback.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

# subcommand -> module with `add_arguments(parser)` and `run(args)`
COMMANDS = {
    "train": ("p2p_mjx.train_cli", "train a policy with PPO (gin-configured, resumable)"),
    "sweep": ("p2p_mjx.sweep_cli", "train K reward-weight variants in one vmapped program"),
    "sweep-report": ("p2p_mjx.sweep_report", "a sweep's variants side by side: markdown table + PNG curves"),
    "export": ("p2p_mjx.export", "export a run's actor to a standalone .npz policy"),
    "plot": ("p2p_mjx.plotting", "plot a run's learning curves to PNG"),
    "eval": ("p2p_mjx.eval_cli", "evaluate a policy with the paper's protocols (MJX)"),
    "bench": ("p2p_mjx.bench", "throughput benchmarks (env stepping)"),
    "sim2sim": ("p2p_mjx.sim2sim", "CPU MuJoCo 1 kHz rollout of a .npz policy on a command script (no JAX)"),
    "demo": ("p2p_mjx.demo", "the default policy walking a built-in script in CPU MuJoCo"),
}


from p2p_mjx.errors import UserError  # noqa: E402  (re-exported: `from p2p_mjx.cli import UserError`)


def _user_errors():
    from p2p_mjx.config import ConfigError
    errs = [UserError, ConfigError, FileNotFoundError]
    try:
        from p2p_mjx.policy_np import PolicyFormatError
        errs.append(PolicyFormatError)
    except ImportError:
        pass
    return tuple(errs)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The full parser; only `command`'s module is imported (the others pull in JAX for nothing)."""
    p = argparse.ArgumentParser(prog="p2p-mjx", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    for name, (mod, help_) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_)
        sp.set_defaults(_module=mod)
        if name == command:
            importlib.import_module(mod).add_arguments(sp)
    return p


# CPU-rollout commands: one BLAS thread (set before numpy loads). The policy MLP's matrix-vector
# products are tiny; OpenBLAS's thread pool makes them 10-50x slower on a busy machine.
_SINGLE_THREAD = ("sim2sim", "demo")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in _SINGLE_THREAD:
        for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(v, "1")
        if "--video" in argv:  # offscreen GL: MuJoCo reads MUJOCO_GL when it first renders
            os.environ.setdefault("MUJOCO_GL", "egl")
    args = build_parser(argv[0] if argv else None).parse_args(argv)
    args._argv = argv  # the command line as given (reports record it)
    try:
        rc = importlib.import_module(args._module).run(args)
    except _user_errors() as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
