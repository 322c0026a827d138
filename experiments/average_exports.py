"""Average the weights of exported policies that share one normalizer and config (a "model soup").

    python experiments/average_exports.py A.npz B.npz [C.npz ...] --out SOUP.npz

Exports fine-tuned from one start (the same `--init_from` run, the same bindings) differ only in
their layers and action std; their mean is a policy of the same shape. Every other array must be
equal in all inputs (the observation normalizer above all: a layer averaged across two
normalizations would read the observations of neither), else the script stops naming the key and
the files. The layers (`w<i>`, `b<i>`) and `action_std` become the plain mean (computed in float64,
stored in the inputs' dtype); `checkpoint_update` and `checkpoint_env_steps` become -1 (no one
checkpoint holds these weights) and `averaged_from` lists each input as `path@update sha256` (a
soup can itself be an input). The output is validated as the .npz loader would and written
atomically (`p2p_mjx.export.write_policy`, the exporter's own writer).
"""
from __future__ import annotations

import argparse
import hashlib
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

AVERAGED = ("action_std",)         # besides the layers
PER_CHECKPOINT = ("checkpoint_update", "checkpoint_env_steps")  # set to -1
SOUP_KEY = "averaged_from"  # replaced (an input may be a soup)


class BadInput(ValueError):
    pass


def _is_layer(key: str) -> bool:
    return key[:1] in "wb" and key[1:].isdigit()


def average(arrays: list[dict], labels: list[str]) -> dict:
    """The soup of `arrays` (dicts of an export's keys; `labels` name them in errors and in
    `averaged_from`); BadInput names the first disagreement."""
    if len(arrays) < 2:
        raise BadInput(f"expected at least two exports, got {len(arrays)}")
    first, lab0 = arrays[0], labels[0]
    keys = sorted(set(first) - {SOUP_KEY})  # sorted: the first disagreement named is the same every run
    for a, lab in zip(arrays[1:], labels[1:]):
        if set(a) - {SOUP_KEY} != set(keys):
            extra = sorted((set(a) - {SOUP_KEY}) ^ set(keys))
            raise BadInput(f"{lab}: keys {extra} are in only one of it and {lab0}")
        for k in keys:
            x, y = np.asarray(first[k]), np.asarray(a[k])
            if x.shape != y.shape or x.dtype != y.dtype:
                raise BadInput(f"{lab}: {k} is {y.dtype}{list(y.shape)}, {lab0} has {x.dtype}{list(x.shape)}")
            if not (_is_layer(k) or k in AVERAGED or k in PER_CHECKPOINT) and not np.array_equal(x, y):
                raise BadInput(f"{lab}: {k} differs from {lab0}'s; only exports with one normalizer and "
                               "config can be averaged")
    out = {k: first[k] for k in keys}
    for k in keys:
        if _is_layer(k) or k in AVERAGED:
            stack = np.stack([np.asarray(a[k], np.float64) for a in arrays])
            out[k] = stack.mean(axis=0).astype(np.asarray(first[k]).dtype)
    for k in PER_CHECKPOINT:
        if k in out:
            out[k] = np.int64(-1)
    out[SOUP_KEY] = np.asarray(labels, dtype=np.str_)
    return out


def _load(path: str) -> tuple[dict, str]:
    """An export's arrays (read and validated by the .npz loader, errors naming `path`) and its label
    `path@update sha256`."""
    from p2p_mjx.policy_np import NumpyPolicy
    a = NumpyPolicy.load(path).arrays
    digest = hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()
    return a, f"{path}@{int(a.get('checkpoint_update', -1))} {digest}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("inputs", nargs="+", help="exported policies (.npz), two or more")
    p.add_argument("--out", required=True, help="the averaged policy (.npz)")
    args = p.parse_args(argv)
    from p2p_mjx.export import write_policy
    try:
        loaded = [_load(path) for path in args.inputs]
        arrays, labels = [a for a, _ in loaded], [lab for _, lab in loaded]
        soup = average(arrays, args.inputs)
        soup[SOUP_KEY] = np.asarray(labels, dtype=np.str_)  # with each input's update and hash
        write_policy(soup, args.out, source=f"the mean of {', '.join(args.inputs)}")
    except (OSError, ValueError) as e:
        print(f"average_exports: {e}", file=sys.stderr)
        return 1
    print(f"wrote {args.out}: the mean of {len(arrays)} exports")
    for lab in labels:
        print(f"  {lab}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
