"""`p2p-mjx eval`: every protocol at a tiny size on CPU with a stand-in policy; metrics.json schemas;
the numbers recomputed with plain numpy from the logged trajectories (trajectories.npz); one clear
error per bad argument; docs/RESULTS.md generation.

One `eval all` run (module fixture) produces the four protocol folders; every MJX protocol uses the
same env config and batch size, so the whole file compiles one init and one chunk function.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from p2p_mjx import cli, eval_metrics
from p2p_mjx.config import EnvConfig
from test_sim2sim import write_stand_in_npz
from train_fixtures import tmpdir

CFG = EnvConfig()
DT = CFG.dt
STAND, MOVE, SETTLE = 0.3, 0.9, 0.2  # short: the random stand-in policy falls within ~2 s
TINY = ["--n", "4", "--batch", "4", "--durations", str(MOVE), "--stand", str(STAND), "--settle", str(SETTLE),
        "--traj-robots", "0", "--seed", "3"]
HW = ["--hw-groups", "2", "--hw-durations", "0.9", "--workers", "2", "--delay-ms", "3"]
SWEEP = ["--push", "0.0", "1.0", "--friction", "0.3", "--payload", "10", "--gain", "0.8", "--robust-duration", str(MOVE)]


@pytest.fixture(scope="module")
def policy():
    # smoke.gin's actor size, 4 robots, one 0.9 s group: the compiled rollout that
    # notebooks/reward_ablation.ipynb's tiny evaluation of a smoke sweep reuses (tests/test_notebooks.py)
    return write_stand_in_npz(tmpdir("evalpol") / "stand_in.npz", scale=0.02, hidden=(32, 32))


@pytest.fixture(scope="module")
def all_out(policy):
    out = tmpdir("evalall")
    assert cli.main(["eval", "all", "--policy", str(policy), "--out", str(out), *TINY, *HW, *SWEEP]) == 0
    return out


def _load(out, proto):
    m = json.loads((out / proto / "metrics.json").read_text())
    with np.load(out / proto / "trajectories.npz") as z:
        a = {k: z[k] for k in z.files}
    for f in m["figures"]:
        size = (out / proto / f).stat().st_size
        assert 5_000 < size < 250_000, (f, size)
    assert (out / proto / "table.md").read_text().startswith("|")
    return m, a


def _close(got, want, tol=1e-6):
    if want is None or (isinstance(want, float) and math.isnan(want)):
        assert got is None
    else:
        assert got == pytest.approx(want, abs=tol)


# ------------------------------------------------------------- independent numpy recomputation
def _err(start, xi, pose):
    """final - target in the start frame (written out again, not eval_metrics.start_frame_error)."""
    th = start[2]
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    target = start[:2] + R @ xi[:2]
    e = R.T @ (pose[:2] - target)
    return np.array([e[0], e[1], pose[2] - start[2] - xi[2]])


def _n(T):
    return int(round(T / DT))


def _rising(c, lo, hi):
    c = c > 0.5
    return sum(int(c[t, f] and not c[t - 1, f]) for t in range(lo + 1, hi + 1) for f in (0, 1))


def _sparc(v, dt):
    nfft = 2 ** (int(np.ceil(np.log2(len(v)))) + 4)
    freq = np.fft.fftfreq(nfft, dt)[: nfft // 2]
    mag = np.abs(np.fft.fft(v, nfft))[: nfft // 2]
    mag = mag / np.abs(np.fft.fft(v, nfft)).max()
    sel = freq <= 10.0
    freq, mag = freq[sel], mag[sel]
    i = np.nonzero(mag >= 0.05)[0]
    freq, mag = freq[i[0]:i[-1] + 1], mag[i[0]:i[-1] + 1]
    return -np.sum(np.hypot(np.diff(freq) / (freq[-1] - freq[0]), np.diff(mag)))


def _settle(speed, e, r):
    w = speed[e + 1:r + 1]
    above = [j for j in range(len(w)) if w[j] >= 0.05]
    if not above:
        return 0.0
    return math.nan if above[-1] == len(w) - 1 else (above[-1] + 1) * DT


def _mean(x):
    x = [v for v in x if not math.isnan(v)]
    return float(np.mean(x)) if x else None


def _single_like(a, n_moves=1):
    """Per robot: (err at rest, fell by rest, steps, min steps, settle, sparc) of the move, from traj_*."""
    P, C, F, V = a["traj_pose"], a["traj_contact"], a["traj_fell"], np.linalg.norm(a["traj_vxy"], axis=-1)
    out = []
    for i in range(len(P)):
        xi, T = a["xis"][i, 0], float(a["Ts"][i, 0])
        s = _n(STAND) - 1
        e = s + _n(T)
        r = e + _n(SETTLE)
        # the env's own period-start pose agrees with the log index convention
        th = P[i, s, 2]
        R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        np.testing.assert_allclose(a["traj_p_end"][i, s], P[i, s, :2] + R @ xi[:2], atol=2e-4)
        lim = [0.6 * 0.45 if xi[0] >= 0 else 0.4 * 0.45, 0.4 * 0.45, 0.6 * 0.45]
        mn = math.ceil(max(abs(xi[0]) / lim[0], abs(xi[1]) / lim[1], abs(xi[2]) / lim[2]) - 1e-9)
        out.append(dict(err=_err(P[i, s], xi, P[i, r]), fell=bool(F[i, :r + 1].max() > 0.5), steps=_rising(C[i], s, r),
                        min_steps=mn, settle=_settle(V[i], e, r), sparc=_sparc(V[i, s + 1:r + 1], DT), s=s, e=e, r=r,
                        xi=xi))
    return out


# ------------------------------------------------------------------------------- the protocols
def test_single(all_out):
    m, a = _load(all_out, "single")
    assert m["protocol"] == "single" and set(m["groups"]) == {f"{MOVE:.1f}"} and m["figures"] == ["fig4_single.png"]
    for k in ("commit", "device", "date", "command", "policy", "wall_s", "definitions", "overall"):
        assert k in m
    g = m["groups"][f"{MOVE:.1f}"]
    keys = {"duration_s", "n", "fall_rate", "pos_err_mean", "pos_err_std", "heading_err_mean", "heading_err_std",
            "steps_mean", "min_steps_mean", "scheduled_steps_mean", "steps_over_min_mean", "settle_time_mean",
            "settled_frac", "sparc_mean"}
    assert keys <= set(g) and g["n"] == 4
    rows = _single_like(a)
    ok = [r for r in rows if not r["fell"]]
    assert g["fall_rate"] == pytest.approx(1 - len(ok) / len(rows))
    assert ok, "the stand-in policy fell everywhere: nothing to compare"
    pos = [float(np.hypot(*r["err"][:2])) for r in ok]
    _close(g["pos_err_mean"], float(np.mean(pos)))
    _close(g["pos_err_std"], float(np.std(pos)))
    _close(g["heading_err_mean"], float(np.mean([abs(r["err"][2]) for r in ok])))
    _close(g["steps_mean"], float(np.mean([r["steps"] for r in ok])))
    _close(g["min_steps_mean"], float(np.mean([r["min_steps"] for r in ok])))
    _close(g["scheduled_steps_mean"], 2 * MOVE / 0.9)
    _close(g["settle_time_mean"], _mean([r["settle"] for r in ok]))
    _close(g["sparc_mean"], _mean([r["sparc"] for r in ok]), 1e-6)
    xi = np.array([r["xi"] for r in ok], np.float64)
    ach = xi + np.array([r["err"] for r in ok])
    _close(g["covered"], 1 - sum(pos) / float(np.sum(np.hypot(xi[:, 0], xi[:, 1]))))
    for k, name in enumerate(("x", "y", "heading")):
        _close(g[f"gain_{name}"], float(ach[:, k] @ xi[:, k] / (xi[:, k] @ xi[:, k])))


def test_continuous(all_out):
    m, a = _load(all_out, "continuous")
    assert m["protocol"] == "continuous" and m["n_cmds"] == 5 and len(m["commands"]) == 5
    assert m["figures"] == ["fig5_tracking.png"]
    P, F, C = a["traj_pose"], a["traj_fell"], a["traj_contact"]
    assert np.all(np.isclose(a["Ts"][:, :5], MOVE)) and np.all(a["xis"][:, 5] == 0)
    scored = 0
    for k in range(5):
        row = m["commands"][k]
        assert {"x_mean", "x_std", "y_mean", "y_std", "heading_mean", "heading_std", "x_abs_mean", "fall_rate",
                "steps_mean", "min_steps_mean", "sparc_mean"} <= set(row)
        s = _n(STAND) + k * _n(MOVE) - 1
        e = s + _n(MOVE)
        r = e + (_n(SETTLE) if k == 4 else 0)
        errs, steps, fell = [], [], []
        for i in range(len(P)):
            f = bool(F[i, :r + 1].max() > 0.5)
            fell.append(f)
            if not f:
                errs.append(_err(P[i, s], a["xis"][i, k], P[i, e]))
                steps.append(_rising(C[i], s, r))
        assert row["fall_rate"] == pytest.approx(np.mean(fell))
        if errs:
            E = np.array(errs)
            for j, ax in enumerate(("x", "y", "heading")):
                _close(row[f"{ax}_mean"], float(E[:, j].mean()))
                _close(row[f"{ax}_std"], float(E[:, j].std()))
            _close(row["steps_mean"], float(np.mean(steps)))
        else:
            assert row["x_mean"] is None
        scored += bool(errs)
    assert scored >= 1  # the recomputation above ran for at least one command
    largest = [abs(c["x_mean"]) for c in m["commands"] if c["x_mean"] is not None]
    _close(m["largest_abs_mean_x"], max(largest) if largest else None)


def test_robustness(all_out):
    m, a = _load(all_out, "robustness")
    assert set(m["sweeps"]) == {"push", "friction", "payload", "gain"}
    assert sorted(m["figures"]) == sorted(f"robustness_{k}.png" for k in m["sweeps"])
    rows = _single_like(a)
    names, values, which = a["sweep_names"], a["sweep_values"], a["sweep_index"]
    assert len(rows) == 4 * len(names)
    for j, (name, v) in enumerate(zip(names, values)):
        pt = next(p for p in m["sweeps"][str(name)]["points"] if p["value"] == pytest.approx(v))
        g = [r for r, w in zip(rows, which) if w == j]
        assert pt["n"] == 4 and pt["fall_rate"] == pytest.approx(np.mean([r["fell"] for r in g]))
        ok = [r for r in g if not r["fell"]]
        _close(pt["pos_err_mean"], float(np.mean([np.hypot(*r["err"][:2]) for r in ok])) if ok else None)
        _close(pt["heading_err_mean"], float(np.mean([abs(r["err"][2]) for r in ok])) if ok else None)
    # the push is really applied: the base velocity jumps by about the push at push_step
    t = int(m["push_step"])
    pushed = np.nonzero((names[which] == "push") & (values[which] == 1.0))[0]
    assert len(pushed) == 4
    for i in pushed:
        jump = np.linalg.norm(a["traj_vxy"][i, t] - a["traj_vxy"][i, t - 1])
        assert jump > 0.5, jump
    assert np.all(np.isnan(a["mu"][names[which] != "friction"])) and np.all(a["mu"][names[which] == "friction"] == np.float32(0.3))


def test_hardware(all_out):
    m, a = _load(all_out, "hardware")
    assert m["protocol"] == "hardware" and m["workers"] == 2 and m["delay_ms"] == 3 and m["noise"]
    r = m["by_duration"]["0.9"]
    assert {"n", "fall_rate", "x_abs_mean", "x_abs_std", "y_abs_mean", "heading_abs_mean", "heading_abs_std",
            "steps_mean"} <= set(r) and r["n"] == 2
    errs, fell = [], []
    for i in range(len(a["T"])):
        n = int(a["trace_len"][i])
        x, y, yaw, cmd = (a[f"trace_{k}"][i, :n] for k in ("x", "y", "yaw", "cmd"))
        i0 = int(np.nonzero(cmd == 0)[0][0])  # the controller's first tick of the move: its start pose
        e = _err(np.array([x[i0], y[i0], yaw[i0]]), a["xi"][i], np.array([x[-1], y[-1], yaw[-1]]))
        fell.append(bool(a["fell"][i]))
        if not a["fell"][i]:
            errs.append(np.abs(e))
    assert r["fall_rate"] == pytest.approx(np.mean(fell))
    assert errs, "no hardware rollout stood to the reading: the recomputation would check nothing"
    E = np.array(errs)
    for j, ax in enumerate(("x", "y", "heading")):
        _close(r[f"{ax}_abs_mean"], float(E[:, j].mean()))
        _close(r[f"{ax}_abs_std"], float(E[:, j].std()))
    np.testing.assert_allclose(a["xi"], np.array(m["velocities"]) * 0.9)


def test_report_and_results_md(all_out, tmp_path):
    idx = json.loads((all_out / "metrics.json").read_text())
    assert idx["protocol"] == "all" and set(idx["protocols"]) == {"single", "continuous", "hardware", "robustness"}
    rep = (all_out / "report.md").read_text()
    assert "paper" in rep and "SPARC" in rep and "Minimum steps" in rep
    for proto, r in idx["protocols"].items():
        for f in r["figures"]:
            assert f"({proto}/{f})" in rep
    md = tmp_path / "docs" / "RESULTS.md"
    assert cli.main(["eval", "results", "--from", str(all_out), "--results-md", str(md)]) == 0
    text = md.read_text()
    assert idx["commit"] and f"commit: `{idx['commit']}`" in text and idx["device"] in text and idx["date"] in text
    assert any(l.startswith("- command: `p2p-mjx eval all") for l in text.splitlines()[:8])  # at the top
    links = [l.split("](")[1].rstrip(")") for l in text.splitlines() if l.startswith("![")]
    assert len(links) == 7 and all((md.parent / l).is_file() for l in links)
    # the single table's numbers are the metrics file's, not re-derived
    g = idx["protocols"]["single"]["groups"][f"{MOVE:.1f}"]
    if g["pos_err_mean"] is not None:
        assert f"{g['pos_err_mean']:.3f}" in text


def test_single_cli_reuses_the_compile(policy, all_out, tmp_path, capsys):
    import time
    from p2p_mjx import evaluate
    n_compiled = len(evaluate._ROLLOUTS)
    t0 = time.time()
    assert cli.main(["eval", "single", "--policy", str(policy), "--out", str(tmp_path), *TINY]) == 0
    assert len(evaluate._ROLLOUTS) == n_compiled and time.time() - t0 < 60
    assert json.loads((tmp_path / "metrics.json").read_text())["protocol"] == "single"
    assert "| 0.9 |" in capsys.readouterr().out


def test_metric_helpers():
    assert eval_metrics.touchdowns(np.array([[1, 1], [0, 1], [1, 1], [0, 0], [1, 1]]), 0, 4) == 3
    assert eval_metrics.settle_time(np.array([1, 1, 0.1, 0.01, 0.0]), 0, 4, 0.01) == pytest.approx(0.02)
    assert math.isnan(eval_metrics.settle_time(np.array([0, 0, 0, 1.0]), 0, 3, 0.01))
    t = np.arange(200) * 0.01
    bell = np.sin(np.pi * t / 2.0) ** 2
    wobbly = bell * (1 + 0.5 * np.sin(2 * np.pi * 2.2 * t))
    assert -1.8 < eval_metrics.sparc(bell, 0.01) < -1.4 and eval_metrics.sparc(wobbly, 0.01) < eval_metrics.sparc(bell, 0.01)
    assert eval_metrics.sparc(bell, 0.01) == pytest.approx(_sparc(bell, 0.01))
    assert list(eval_metrics.min_steps(np.array([[0.54, 0, 0], [-0.2, 0, 0], [0, 0, 0]]), CFG.commands)) == [2, 2, 0]
    # two commands: (0.6, 0.8, 0.5) reached to e = (-0.3, 0.4, 0) (|e_xy| 0.5 of 1.0), and (0.3, 0, -0.5)
    # not moved at all (e = -xi); a third one masked out
    xi = np.array([[0.6, 0.8, 0.5], [0.3, 0.0, -0.5], [9.0, 9.0, 9.0]])
    err = np.array([[-0.3, 0.4, 0.0], [-0.3, 0.0, 0.5], [0.0, 0.0, 0.0]])
    r = eval_metrics.response(xi, err, np.array([True, True, False]))
    assert r["covered"] == pytest.approx(1 - (0.5 + 0.3) / (1.0 + 0.3))
    # achieved x (0.3, 0), y (1.2, 0), heading (0.5, 0)
    assert r["gain_x"] == pytest.approx(0.18 / 0.45) and r["gain_y"] == pytest.approx(0.96 / 0.64)
    assert r["gain_heading"] == pytest.approx(0.25 / 0.5)
    assert eval_metrics.response(np.zeros((2, 3)), np.zeros((2, 3)))["covered"] is None


# ------------------------------------------------------------------------------- bad arguments
@pytest.mark.parametrize("argv, match", [
    (["eval", "walk", "--policy", "P", "--out", "O"], "unknown protocol 'walk'"),
    (["eval", "single", "--policy", "P", "--out", "O", "--n", "0"], "--n must be > 0"),
    (["eval", "hardware", "--policy", "P", "--out", "O", "--hw-groups", "-1"], "--hw-groups must be > 0"),
    (["eval", "single", "--policy", "P", "--out", "O", "--batch", "0"], "--batch must be > 0"),
    (["eval", "single", "--policy", "P", "--out", "O", "--durations", "0"], "--durations must all be > 0"),
    (["eval", "single", "--out", "O"], "--policy is required"),
    (["eval", "results"], "--from"),
])
def test_bad_arguments(argv, match, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and match in err[0], err


def test_bad_policies(tmp_path, capsys):
    missing = tmp_path / "none.npz"
    other = write_stand_in_npz(tmp_path / "g1.npz", robot_name=np.str_("g1"))
    from p2p_mjx.robot import robot_spec
    names = np.asarray(list(reversed(robot_spec().joint_names)), dtype=np.str_)
    joints = write_stand_in_npz(tmp_path / "joints.npz", joint_names=names)
    rundir = tmp_path / "notarun"
    rundir.mkdir()
    for pol, match in ((missing, "none.npz: policy file not found"), (other, "policy is for robot 'g1'"),
                       (joints, "joints.npz"), (rundir, "without config.json")):
        assert cli.main(["eval", "single", "--policy", str(pol), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and match in err[0], err
    # an env config (gin) whose action pipeline differs from the policy's: here a gait prior it was not trained with
    ok = write_stand_in_npz(tmp_path / "ok.npz")
    assert cli.main(["eval", "single", "--policy", str(ok), "--out", str(tmp_path / "o"),
                     "--gin_param", "EnvConfig.gait_prior_amp=0.25"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "trained with gait_prior_amp 0.0, the given EnvConfig has 0.25" in err[0], err
    assert cli.main(["eval", "results", "--from", str(tmp_path)]) == 2
    assert "not the output folder of `p2p-mjx eval all`" in capsys.readouterr().err


def test_rollout_is_shared_by_configs_that_differ_only_in_episode_length(policy):
    from p2p_mjx import evaluate
    from p2p_mjx.policy_np import NumpyPolicy
    pol = NumpyPolicy.load(policy)
    r = evaluate.get_rollout(EnvConfig(episode_length_s=2.0), 4, pol)  # smoke.gin's episodes
    assert r is evaluate.get_rollout(CFG, 4, pol) and r.env.cfg == CFG
    assert evaluate.get_rollout(EnvConfig(gait_prior_amp=0.25), 4, pol) is not r


def test_simulate_progress_counts_every_chunk_of_every_batch(policy, all_out, capsys):
    """8 robots in batches of 4 (the compiled rollout of the fixture): the bar ends at 2 x chunks."""
    from p2p_mjx import evaluate
    from p2p_mjx.policy_np import NumpyPolicy
    pol = NumpyPolicy.load(policy)
    xis = np.zeros((8, evaluate.SCRIPT_LEN, 3), np.float32)
    xis[:, 0, 0] = 0.2
    Ts = np.full((8, evaluate.SCRIPT_LEN), MOVE, np.float32)
    capsys.readouterr()
    kw = dict(stand_s=STAND, tail_s=0.0, batch=4)
    quiet = evaluate.simulate(pol, CFG, xis, Ts, progress=False, **kw)
    assert capsys.readouterr().err == ""
    sim = evaluate.simulate(pol, CFG, xis, Ts, progress=True, **kw)
    total = 2 * -(-sim["n_steps"] // evaluate.CHUNK)
    err = capsys.readouterr().err
    assert f"rollout: 8 robots x {sim['n_steps']} steps" in err and f" {total}/{total} " in err, err
    np.testing.assert_array_equal(sim["logs"]["pose"], quiet["logs"]["pose"])


def test_single_p2p_keeps_its_earlier_api(policy, all_out, tmp_path):
    """sweep.py / analysis.py call single_p2p(jax_policy(pol), ...) -> dict with NaN floats and lists."""
    from p2p_mjx import evaluate
    from p2p_mjx.policy_np import NumpyPolicy
    res = evaluate.single_p2p(evaluate.jax_policy(NumpyPolicy.load(policy)), CFG, n_per_group=4, durations=(MOVE,),
                              stand_s=STAND, settle_s=SETTLE, seed=1, batch=4)
    g = res["groups"][f"{MOVE:.1f}"]
    assert isinstance(g["pos_err_mean"], float) and len(g["pos_err"]) == len(g["fell"]) == 4
    # the signed errors are the unsigned lists' source, and the group's gains follow from them
    e, xi = np.array(g["error"]), np.array(g["displacement"])
    assert e.shape == (4, 3) and not np.isnan(e).any()
    assert np.array(g["error_end"]).shape == (4, 3) and not np.array_equal(g["error_end"], e)  # 1 s apart
    np.testing.assert_allclose(np.hypot(e[:, 0], e[:, 1]), g["pos_err"], rtol=1e-6)
    np.testing.assert_allclose(np.abs(e[:, 2]), g["heading_err"], rtol=1e-6)
    gain_x = np.sum((xi[:, 0] + e[:, 0]) * xi[:, 0]) / np.sum(xi[:, 0] ** 2)
    assert abs(gain_x - g["gain_x"]) < 1e-6
    # the host, for pairings across hosts: "cpu: <model> (<vector unit>), N cores", or the accelerator's kind
    assert res["device"].startswith(("cpu: ", "gpu: ", "cuda: ", "rocm: ", "tpu: ")) and len(res["device"]) > 6
    evaluate.write(res, tmp_path)
    assert (tmp_path / "table.md").read_text().startswith("| T_c")


def test_commit_is_marked_dirty_when_tracked_files_differ(tmp_path):
    import subprocess
    from p2p_mjx.eval_cli import _git_commit
    git = lambda *a: subprocess.run(["git", "-c", "user.email=t@t", "-c", "user.name=t", *a], cwd=tmp_path,
                                    check=True, capture_output=True, text=True).stdout.strip()
    git("init", "-q")
    (tmp_path / "f.txt").write_text("a")
    git("add", "f.txt")
    git("commit", "-q", "-m", "one")
    head = git("rev-parse", "HEAD")
    (tmp_path / "new.txt").write_text("untracked files do not count")
    assert _git_commit(tmp_path) == head
    (tmp_path / "f.txt").write_text("b")
    assert _git_commit(tmp_path) == head + "+dirty"
    assert _git_commit(tmp_path / "missing") is None


def test_report_device_names_the_cpu(monkeypatch, tmp_path):
    """Report headers name the processor and its cores, not JAX's bare "cpu: cpu"."""
    import os

    from p2p_mjx import eval_cli
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Test CPU 9000\nflags\t\t: fpu\n")
    real_open = open
    monkeypatch.setattr("builtins.open", lambda p, *a, **k: real_open(info if p == "/proc/cpuinfo" else p, *a, **k))
    assert eval_cli.host_cpu() == f"Test CPU 9000, {os.cpu_count()} cores"
    assert eval_cli._jax_device() == f"cpu: Test CPU 9000, {os.cpu_count()} cores"  # the suite runs on CPU JAX
    # The widest vector unit XLA compiles for is named: AVX-512 above AVX2, from the first flags line.
    info.write_text("model name\t: Test CPU 9000\nflags\t\t: fpu avx avx2 fma\n"
                    "model name\t: Other\nflags\t\t: avx512f\n")
    assert eval_cli.host_cpu() == f"Test CPU 9000 (AVX2), {os.cpu_count()} cores"
    info.write_text("model name\t: Test CPU 9000\nflags\t\t: avx2 avx512f avx512bw\n")
    assert eval_cli.host_cpu() == f"Test CPU 9000 (AVX-512), {os.cpu_count()} cores"


def test_report_header_names_the_versions():
    """Report headers carry the versions that decide a rollout's numbers, read from the installed dists."""
    import jax
    import mujoco

    from p2p_mjx import eval_cli, eval_report
    v = eval_cli.software_versions()
    assert f"jax {jax.__version__}" in v and f"mujoco {mujoco.__version__}" in v and "mujoco-mjx " in v
    md = eval_report.render_report({"versions": v, "protocol": "single"}, {}, lambda p, f: f)
    assert f"- versions: {v}" in md
    assert "- versions" not in eval_report.render_report({"protocol": "single"}, {}, lambda p, f: f)  # older metrics


def test_paired_diff_mean_and_standard_error():
    """Differences (1, 3): mean 2, sample std sqrt(2), standard error sqrt(2)/sqrt(2) = 1; one pair has
    no standard error."""
    assert eval_metrics.paired_diff([1.0, 3.0]) == pytest.approx((2.0, 1.0))
    m, se = eval_metrics.paired_diff([0.5])
    assert m == 0.5 and math.isnan(se)
