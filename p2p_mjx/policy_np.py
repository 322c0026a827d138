"""A trained actor as plain numpy: load an exported .npz and map one observation to one action.

No JAX here (deploy machines and notebooks load policies without it). `NumpyPolicy(obs)` returns the
deterministic action exactly as Brax's deterministic mode computes it: normalize with the saved
running-statistics mean/std, the ELU MLP, then the distribution's mode (the mean for "normal";
tanh of the mean half for "tanh_normal"). Actions are in policy units: the env (and deploy) turn them
into joint targets with `default_qpos + action_scale * clip(action, -action_clip, action_clip)`.

Every file is validated on load; anything off raises PolicyFormatError with the file and field.
"""
from __future__ import annotations

import json
import pathlib
import zipfile

import numpy as np

FORMAT_VERSION = 1
# key -> expected ndim ("layers" are checked separately: w0, b0, ... w{n-1}, b{n-1})
REQUIRED = {
    "format_version": 0, "robot_name": 0, "joint_names": 1, "default_qpos": 1, "action_scale": 0,
    "action_clip": 0, "obs_mean": 1, "obs_std": 1, "obs_clip": 0, "num_layers": 0, "activation": 0, "distribution": 0,
    "obs_frames": 0, "obs_layout_names": 1, "obs_layout_sizes": 1, "obs_layout_scales": 1,
    "command_obs_scale": 1, "policy_dt": 0, "config_hash": 0, "config_json": 0,
}


class PolicyFormatError(ValueError):
    """An exported policy that is missing something, malformed, or made for another robot."""


def _elu(x):
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))


class NumpyPolicy:
    def __init__(self, arrays: dict, source: str = "<memory>"):
        self.source = source
        self._validate(arrays)
        a = arrays
        self.weights = [np.asarray(a[f"w{i}"], np.float64) for i in range(int(a["num_layers"]))]
        self.biases = [np.asarray(a[f"b{i}"], np.float64) for i in range(int(a["num_layers"]))]
        self.obs_mean = np.asarray(a["obs_mean"], np.float64)
        self.obs_std = np.asarray(a["obs_std"], np.float64)
        self.obs_clip = float(a["obs_clip"])  # |normalized obs| bound, 0 = none
        self.distribution = str(a["distribution"])
        self.robot_name = str(a["robot_name"])
        self.joint_names = tuple(str(n) for n in a["joint_names"])
        self.default_qpos = np.asarray(a["default_qpos"], np.float64)
        self.action_scale = float(a["action_scale"])
        self.action_clip = float(a["action_clip"])
        self.policy_dt = float(a["policy_dt"])
        self.obs_frames = int(a["obs_frames"])
        self.obs_layout = tuple(zip((str(n) for n in a["obs_layout_names"]), (int(s) for s in a["obs_layout_sizes"]),
                                    (float(s) for s in a["obs_layout_scales"])))
        self.command_obs_scale = np.asarray(a["command_obs_scale"], np.float64)
        self.config_hash = str(a["config_hash"])
        self.config = json.loads(str(a["config_json"]))
        self.arrays = dict(a)
        # one-observation path (the 100 Hz deploy loop): float32 like the trained network, weights
        # transposed so each layer is a contiguous matrix-vector product; batched calls compute in
        # float64. Both agree with the Flax actor to 1e-5 (tests/test_export.py).
        self._wt32 = [np.ascontiguousarray(w.T, np.float32) for w in self.weights]
        self._b32 = [b.astype(np.float32) for b in self.biases]
        self._mean32, self._inv_std32 = self.obs_mean.astype(np.float32), (1.0 / self.obs_std).astype(np.float32)

    @property
    def obs_size(self) -> int:
        return self.weights[0].shape[0]

    @property
    def action_size(self) -> int:
        return len(self.joint_names)

    @classmethod
    def load(cls, path, expect_joint_names=None, expect_robot: str | None = None) -> "NumpyPolicy":
        """Load and validate `path`; optionally insist on a robot name and joint order."""
        path = pathlib.Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: policy file not found")
        try:
            z = np.load(path, allow_pickle=False)
            if not isinstance(z, np.lib.npyio.NpzFile):  # a bare .npy array
                raise ValueError("a single array, not an archive of named arrays")
            with z:
                arrays = {k: z[k] for k in z.files}
        except (ValueError, OSError, zipfile.BadZipFile, EOFError) as e:
            raise PolicyFormatError(f"{path}: not a readable policy .npz ({' '.join(str(e).split())})") from None
        pol = cls(arrays, source=str(path))
        if expect_robot is not None and pol.robot_name != expect_robot:
            raise PolicyFormatError(f"{path}: policy is for robot {pol.robot_name!r}, expected {expect_robot!r}")
        if expect_joint_names is not None and tuple(expect_joint_names) != pol.joint_names:
            exp = tuple(expect_joint_names)
            i = next((i for i, (x, y) in enumerate(zip(exp, pol.joint_names)) if x != y), min(len(exp), len(pol.joint_names)))
            raise PolicyFormatError(f"{path}: joint order differs from the expected one at index {i} "
                                    f"(policy {pol.joint_names[i:i + 1]}, expected {exp[i:i + 1]}; "
                                    f"{len(pol.joint_names)} vs {len(exp)} joints)")
        return pol

    def _validate(self, a: dict) -> None:
        src = self.source

        def fail(msg):
            raise PolicyFormatError(f"{src}: {msg}")

        for k, nd in REQUIRED.items():
            if k not in a:
                fail(f"missing key {k!r}")
            if np.ndim(a[k]) != nd:
                fail(f"{k!r} has shape {np.shape(a[k])}, expected {nd} dimension(s)")
        if int(a["format_version"]) != FORMAT_VERSION:
            fail(f"format_version {int(a['format_version'])}, this loader reads version {FORMAT_VERSION}; re-export the run")
        if str(a["activation"]) != "elu" or str(a["distribution"]) not in ("normal", "tanh_normal"):
            fail(f"unsupported activation/distribution {str(a['activation'])!r}/{str(a['distribution'])!r}")
        nj = len(a["joint_names"])
        n = int(a["num_layers"])
        if n < 1:
            fail("num_layers must be >= 1")
        width = None
        for i in range(n):
            for k in (f"w{i}", f"b{i}"):
                if k not in a:
                    fail(f"missing key {k!r}")
            w, b = np.asarray(a[f"w{i}"]), np.asarray(a[f"b{i}"])
            if w.ndim != 2 or b.shape != (w.shape[1],) or (width is not None and w.shape[0] != width):
                fail(f"layer {i}: w{i} {w.shape} / b{i} {b.shape} do not chain (input width {width})")
            width = w.shape[1]
        want_out = nj * (2 if str(a["distribution"]) == "tanh_normal" else 1)
        if width != want_out:
            fail(f"last layer gives {width} outputs, expected {want_out} for {nj} joints")
        obs = np.asarray(a["w0"]).shape[0]
        for k in ("obs_mean", "obs_std"):
            if np.shape(a[k]) != (obs,):
                fail(f"{k!r} has shape {np.shape(a[k])}, expected ({obs},)")
        if not (np.all(np.isfinite(a["obs_std"])) and np.all(np.asarray(a["obs_std"]) > 0)):
            fail("'obs_std' must be finite and > 0")
        if np.shape(a["default_qpos"]) != (nj,):
            fail(f"'default_qpos' has shape {np.shape(a['default_qpos'])}, expected ({nj},)")
        sizes = np.asarray(a["obs_layout_sizes"])
        if len(a["obs_layout_names"]) != len(sizes) or len(a["obs_layout_scales"]) != len(sizes):
            fail("obs_layout_names/sizes/scales differ in length")
        if int(sizes.sum()) * int(a["obs_frames"]) != obs:
            fail(f"observation layout gives {int(sizes.sum())} x {int(a['obs_frames'])} frames, the actor takes {obs}")
        for i in range(n):
            if not np.all(np.isfinite(a[f"w{i}"])) or not np.all(np.isfinite(a[f"b{i}"])):
                fail(f"layer {i} holds NaN/inf")

    def __call__(self, obs) -> np.ndarray:
        """obs (obs_size,) or (batch, obs_size) -> action (12,) or (batch, 12), deterministic."""
        x = np.asarray(obs)
        if x.shape[-1:] != (self.obs_size,):
            raise ValueError(f"observation has shape {x.shape}, the policy takes (..., {self.obs_size})")
        if x.ndim == 1:
            return self._single(x)
        x = x.astype(np.float64)
        x = (x - self.obs_mean) / self.obs_std
        if self.obs_clip > 0:
            x = np.clip(x, -self.obs_clip, self.obs_clip)
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = x @ w + b
            if i < len(self.weights) - 1:
                x = _elu(x)
        if self.distribution == "tanh_normal":
            x = np.tanh(x[..., : self.action_size])
        return x

    def _single(self, obs) -> np.ndarray:
        x = (obs.astype(np.float32) - self._mean32) * self._inv_std32
        if self.obs_clip > 0:
            np.clip(x, -self.obs_clip, self.obs_clip, out=x)
        last = len(self._wt32) - 1
        for i, (wt, b) in enumerate(zip(self._wt32, self._b32)):
            x = wt @ x
            x += b
            if i < last:
                x = _elu(x)
        if self.distribution == "tanh_normal":
            x = np.tanh(x[: self.action_size])
        return x.astype(np.float64)

    def joint_targets(self, action) -> np.ndarray:
        """Joint position targets before the env's PD pipeline (its delay buffer and low-pass), without
        the gait prior of a policy trained with one (config["env"]["gait_prior_amp"] > 0: the prior
        depends on the gait clock, which p2p_mjx.deploy.P2PController keeps and adds)."""
        return self.default_qpos + self.action_scale * np.clip(action, -self.action_clip, self.action_clip)
