"""experiments/duration_probe.py without a rollout: the progress math on synthetic traces (start-frame
rotation, yaw unwrapping across +-pi, the period's end sample), the script it builds, its input checks."""
from __future__ import annotations

import importlib.util
import math
import pathlib

import numpy as np
import pytest

from p2p_mjx.errors import UserError
from p2p_mjx.sim2sim import parse_script

EXPERIMENTS = pathlib.Path(__file__).resolve().parents[1] / "experiments"


def _load(name):
    """experiments/<name>.py as a module (the scripts are not a package)."""
    spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


dp = _load("duration_probe")
DT = 0.01  # the policy tick, as sim2sim traces it
T = 1.8


def _trace(pose_at, t0=5.0, before=0.5, stand=1.8, move_cmd=3):
    """A sim2sim-like trace: command move_cmd - 1 for `before` s, the move (move_cmd) for T s, its stand
    (move_cmd + 1) for `stand` s, then one more sample of the next command; pose_at(tau) is the pose
    (x, y, yaw wrapped to [-pi, pi)) at tau s after the move starts."""
    n0, n1, n2 = (int(round(d / DT)) for d in (before, T, stand))
    taus = (np.arange(-n0, n1 + n2 + 1)) * DT
    cmd = np.r_[np.full(n0, move_cmd - 1), np.full(n1, move_cmd), np.full(n2, move_cmd + 1), [move_cmd + 2]]
    x, y, yaw = np.array([pose_at(max(tau, 0.0)) for tau in taus]).T
    yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
    return {"t": (t0 + taus).tolist(), "x": x.tolist(), "y": y.tolist(), "yaw": yaw.tolist(), "cmd": cmd.tolist()}


def test_progress_in_the_start_frame():
    """Start at (1, 2) facing +y (yaw pi/2), walk 0.36 m along the own x axis (world +y) at a constant
    speed over T, then drift 0.036 m more during the stand: x progress phi/T, 1.1 at rest; none on y."""
    target, v = 0.36, 0.36 / T

    def pose(tau):
        d = v * min(tau, T) + (0.036 * min((tau - T) / 0.9, 1.0) if tau > T else 0.0)
        return 1.0, 2.0 + d, math.pi / 2

    tr = _trace(pose)
    p = dp.progress(tr, 3, T, 0, target)
    np.testing.assert_allclose(p["progress"], [0.25, 0.5, 0.75, 1.0], atol=1e-9)
    np.testing.assert_allclose(p["achieved"], [0.09, 0.18, 0.27, 0.36], atol=1e-9)
    assert p["rest_progress"] == pytest.approx(1.1)
    assert p["rate"] == pytest.approx(v)
    lateral = dp.progress(tr, 3, T, 1, 0.5)  # the start frame's y is world -x: nothing moved there
    np.testing.assert_allclose(lateral["achieved"] + [lateral["rest"]], 0.0, atol=1e-9)


def test_progress_unwraps_the_yaw():
    """A turn of +0.6 rad from yaw 3.0 crosses +pi (the trace wraps to -pi): progress is still linear."""
    def pose(tau):
        return 0.0, 0.0, 3.0 + 0.6 * min(tau, T) / T

    tr = _trace(pose)
    assert max(tr["yaw"]) < math.pi and min(tr["yaw"]) < -2.5  # it did wrap
    p = dp.progress(tr, 3, T, 2, 0.6)
    np.testing.assert_allclose(p["progress"], [0.25, 0.5, 0.75, 1.0], atol=1e-9)
    assert p["rest_progress"] == pytest.approx(1.0)
    assert p["rate"] == pytest.approx(0.6 / T)


def test_progress_of_a_move_the_trace_never_reaches():
    """A fall during the move: NaN past its last sample, not the last pose held."""
    tr = _trace(lambda tau: (0.1 * tau, 0.0, 0.0))
    cut = tr["cmd"].index(3) + 100  # 1.0 s into the 1.8 s move
    short = {k: v[:cut] for k, v in tr.items()}
    p = dp.progress(short, 3, T, 0, 0.18)
    assert p["progress"][:2] == pytest.approx([0.25, 0.5])
    assert all(math.isnan(v) for v in p["progress"][2:] + [p["rest"], p["rate"]])
    assert all(math.isnan(v) for v in dp.progress(tr, 9, T, 0, 0.18)["progress"])


def test_script_has_each_move_then_a_stand():
    doc, moves = dp.make_script([0.9, 2.7], [0.15, -0.45], [0.4], [0.2], stand=1.2)
    cmds = doc["commands"]
    assert len(cmds) == 2 * 4 * 2 and cmds[1::2] == [{"stand": 1.2}] * 8
    got = [(c["dx"], c["dy"], c["dyaw"], c["duration"]) for c in cmds[0::2]]
    assert got == [(0, 0, 0.135, 0.9), (0, 0, -0.405, 0.9), (0.36, 0, 0, 0.9), (0, 0.18, 0, 0.9),
                   (0, 0, 0.405, 2.7), (0, 0, -1.215, 2.7), (1.08, 0, 0, 2.7), (0, 0.54, 0, 2.7)]
    assert [m["index"] for m in moves] == list(range(0, 16, 2))
    assert [(m["axis"], m["target"]) for m in moves[4:]] == [(2, 0.405), (2, -1.215), (0, 1.08), (1, 0.54)]
    assert len({c["name"] for c in cmds[0::2]}) == 8
    script = parse_script(doc, source="duration_probe")
    assert not script.warnings and [c.standing for c in script.commands] == [False, True] * 8


@pytest.mark.parametrize("kw, flag", [
    ({"durations": [1.0]}, "--durations"),
    ({"durations": [0.0]}, "--durations"),
    ({"yaw_rates": [0.7]}, "--yaw-rates"),
    ({"x_rates": [0.0]}, "--x-rates"),
    ({"y_rates": [-0.5]}, "--y-rates"),
    ({"stand": 0.0}, "--stand"),
])
def test_bad_inputs_name_the_flag(kw, flag):
    args = {"durations": [0.9], "yaw_rates": [0.3], "x_rates": [0.2], "y_rates": [0.2], **kw}
    with pytest.raises(UserError, match=flag):
        dp.make_script(args.pop("durations"), args.pop("yaw_rates"), args.pop("x_rates"), args.pop("y_rates"), **args)


def test_duration_sensitivity_reads_k_from_one_displacement_at_two_durations():
    """0.27 rad over 0.9 s and over 1.8 s: both at the commanded rate (0.3, 0.15 rad/s) is k = 1, both at
    0.3 rad/s k = 0, and 0.3 against 0.2 k = ln 1.5 / ln 2 = 0.584963; rates of opposite sign give NaN;
    rows of another axis or another displacement are not paired."""
    def row(axis, T, target, rate):
        return {"axis": axis, "T": T, "target": target, "mean_rate": rate}

    pairs = dp.duration_sensitivity([row("yaw", 1.8, 0.27, 0.15), row("yaw", 0.9, 0.27, 0.3), row("x", 1.8, 0.27, 0.1),
                                     row("yaw", 2.7, 0.405, 0.15)])
    assert len(pairs) == 1 and pairs[0]["T"] == (0.9, 1.8) and pairs[0]["mean_rate"] == (0.3, 0.15)
    assert pairs[0]["k"] == pytest.approx(1.0)
    k = lambda ra, rb: dp.duration_sensitivity([row("y", 0.9, 0.18, ra), row("y", 1.8, 0.18, rb)])[0]["k"]
    assert k(0.3, 0.3) == pytest.approx(0.0) and k(0.3, 0.2) == pytest.approx(0.584963, abs=1e-6)
    assert math.isnan(k(0.3, -0.1)) and math.isnan(k(float("nan"), 0.1))
    table = dp.format_sensitivity(pairs)
    assert "| yaw | +0.270 | 0.9, 1.8 | +0.300, +0.150 | 1.00 |" in table
