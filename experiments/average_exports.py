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

Branches of one run (`--init_from` the same start with other training-only bindings: reward weights,
the command sampler, the correction target) have configs that differ where the exported policy does
not read them. `--allow-config-difference PATH ...` (dotted paths into `config_json`, e.g.
`env.commands.edge_fraction`; a path also covers everything under it) lets those inputs be averaged:
their `config_json` may differ at those paths and nowhere else (a field an older export lacks reads
as its default), and the soup keeps the first input's `config_json` and `config_hash`. The caller vouches
that the paths are training-only; every array besides the config must still be equal, and a difference
in how the actor's command input is built (`READ_BY_POLICY`, which no array of the export holds) is
refused even where a path names it: such policies read the same inputs as different quantities.
"""
from __future__ import annotations

import argparse
import hashlib
import json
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


CONFIG_KEYS = ("config_json", "config_hash")
# config fields the deploy controller reads to build the actor's input that no array of the export
# holds (obs scales, gains, filters and the gait period are arrays, compared above)
READ_BY_POLICY = ("env.commands.observed_command", "env.commands.rate_obs_period")
_MISSING = "<missing>"


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _normalized(config_json: str) -> dict:
    """config_json with its "env" and "ppo" parts rebuilt as this version's configs, so a field an older
    export lacks reads as its default, as the deploy controller reads it (p2p_mjx.deploy.policy_env_config)."""
    from p2p_mjx.config import EnvConfig, PPOConfig, from_dict, to_dict
    d = json.loads(str(config_json))
    for key, cls in (("env", EnvConfig), ("ppo", PPOConfig)):
        if isinstance(d.get(key), dict):
            # through JSON again so tuples compare equal to the lists an export's JSON holds
            d[key] = json.loads(json.dumps(to_dict(from_dict(cls, d[key])), default=str))
    return d


def config_differences(a_json: str, b_json: str) -> list[str]:
    """The dotted paths at which two `config_json` strings differ, fields missing from one read as
    their defaults (a key no config class knows, missing from one, is a difference)."""
    a, b = _flat(_normalized(a_json)), _flat(_normalized(b_json))
    return sorted(k for k in set(a) | set(b) if a.get(k, _MISSING) != b.get(k, _MISSING))


def _allowed(path: str, allow) -> bool:
    return any(path == p or path.startswith(p + ".") for p in allow)


def average(arrays: list[dict], labels: list[str], allow_config_difference=()) -> dict:
    """The soup of `arrays` (dicts of an export's keys; `labels` name them in errors and in
    `averaged_from`); BadInput names the first disagreement. With `allow_config_difference` (dotted
    paths), `config_json` may differ at those paths only, and the first input's config is kept."""
    if len(arrays) < 2:
        raise BadInput(f"expected at least two exports, got {len(arrays)}")
    first, lab0 = arrays[0], labels[0]
    keys = sorted(set(first) - {SOUP_KEY})  # sorted: the first disagreement named is the same every run
    for a, lab in zip(arrays[1:], labels[1:]):
        if set(a) - {SOUP_KEY} != set(keys):
            extra = sorted((set(a) - {SOUP_KEY}) ^ set(keys))
            raise BadInput(f"{lab}: keys {extra} are in only one of it and {lab0}")
        if allow_config_difference and "config_json" in keys:
            diff = config_differences(first["config_json"], a["config_json"])
            read = [d for d in diff if d in READ_BY_POLICY]
            if read:
                raise BadInput(f"{lab}: config_json differs from {lab0}'s at {read}, which the exported policy "
                               "reads; such exports cannot be averaged")
            bad = [d for d in diff if not _allowed(d, allow_config_difference)]
            if bad:
                raise BadInput(f"{lab}: config_json differs from {lab0}'s at {bad}, outside "
                               f"--allow-config-difference {list(allow_config_difference)}")
        for k in keys:
            if allow_config_difference and k in CONFIG_KEYS:
                continue  # checked above; the first input's config is kept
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
    p.add_argument("--allow-config-difference", nargs="+", default=(), metavar="PATH",
                   help="dotted config_json paths (training-only) at which the inputs' configs may differ; "
                        "the soup keeps the first input's config")
    args = p.parse_args(argv)
    from p2p_mjx.export import write_policy
    try:
        loaded = [_load(path) for path in args.inputs]
        arrays, labels = [a for a, _ in loaded], [lab for _, lab in loaded]
        soup = average(arrays, args.inputs, tuple(args.allow_config_difference))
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
