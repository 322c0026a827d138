"""The GPU-machine shell scripts parse (a syntax error would only show on the device, costing a job)."""
from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

EXPERIMENTS = pathlib.Path(__file__).resolve().parents[1] / "experiments"
SCRIPTS = sorted(EXPERIMENTS.glob("*.sh"))


def _load(name):
    """experiments/<name>.py as a module (the scripts are not a package)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_there_are_scripts():
    assert {"gpu_job.sh", "gpu_pair.sh", "pack_jaxcache.sh"} <= {p.name for p in SCRIPTS}


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_script_parses(script):
    r = subprocess.run(["bash", "-n", str(script)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_pair_splits_its_specs(tmp_path):
    """gpu_pair.sh hands each job its name, gin file, gin bindings and INIT/RESUME (a stub gpu_job.sh
    prints what it got)."""
    exp = tmp_path / "experiments"
    exp.mkdir()
    for name in ("gpu_pair.sh", "pack_jaxcache.sh"):
        (exp / name).write_text((EXPERIMENTS / name).read_text())
    (exp / "gpu_job.sh").write_text('echo "$RUN_NAME|$GIN|$GIN_PARAMS|$INIT|$RESUME|$OUT|$SKIP_INSTALL"\n')
    out = tmp_path / "out"
    env = {"PATH": "/usr/bin:/bin", "OUT": str(out), "SKIP_INSTALL": "1",
           "PAIR_A": "a cfg/a.gin RESUME=ck/a.tgz X.y=1",
           "PAIR_B": "b cfg/b.gin INIT=ck/a.tgz X.y=2 Z.w=3"}
    r = subprocess.run(["bash", "experiments/gpu_pair.sh"], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    got_a = (out / "a.log").read_text().strip().split("|")
    got_b = (out / "b.log").read_text().strip().split("|")
    assert [got_a[0], got_a[1], got_a[2].split(), got_a[3], got_a[4]] == ["a", "cfg/a.gin", ["X.y=1"], "", "ck/a.tgz"]
    assert [got_b[0], got_b[1], got_b[2].split(), got_b[3], got_b[4]] == ["b", "cfg/b.gin", ["X.y=2", "Z.w=3"], "ck/a.tgz", ""]
    assert got_a[5] == str(out / "a") and got_b[5] == str(out / "b") and got_a[6] == got_b[6] == "1"
    # a malformed spec stops the pair before either job starts
    r = subprocess.run(["bash", "experiments/gpu_pair.sh"], cwd=tmp_path, env={**env, "OUT": str(tmp_path / "o2"),
                       "PAIR_B": "onlyname"}, capture_output=True, text=True)
    assert r.returncode == 1 and "expected" in r.stdout and not (tmp_path / "o2" / "a.log").exists()


@pytest.mark.parametrize("script", sorted(EXPERIMENTS.glob("*.py")), ids=lambda p: p.name)
def test_python_script_compiles_and_has_help(script):
    r = subprocess.run(["python3", str(script), "--help"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "usage" in r.stdout, r.stderr


def _pack(path, folder: str | None):
    """A gzip tar holding <folder>/config.json (or a bare config.json when folder is None)."""
    import tarfile
    src = path.parent / f"src_{path.stem}"
    d = src / folder if folder else src
    d.mkdir(parents=True)
    (d / "config.json").write_text("{}")
    with tarfile.open(path, "w:gz") as t:
        t.add(d if folder else d / "config.json", arcname=folder or "config.json")
    return path


def _job(cwd, **env):
    """gpu_job.sh with no training (TRAIN_MIN=0): only its run-finding shell runs."""
    base = {"PATH": "/usr/bin:/bin", "OUT": str(cwd / "out"), "SKIP_INSTALL": "1", "TRAIN_MIN": "0"}
    (cwd / "out").mkdir(exist_ok=True)
    return subprocess.run(["bash", str(EXPERIMENTS / "gpu_job.sh")], cwd=cwd, env={**base, **env},
                          capture_output=True, text=True)


def test_job_unpacks_resume_and_init_archives_under_its_run_name(tmp_path):
    r = _job(tmp_path, RUN_NAME="mine", RESUME=str(_pack(tmp_path / "a.tgz", "other")))
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "runs/mine/config.json").is_file() and not (tmp_path / "runs/other").exists()
    r = _job(tmp_path, RUN_NAME="two", INIT=str(_pack(tmp_path / "bare.tgz", None)))
    assert r.returncode == 1 and "holds no <dir>/config.json" in r.stdout
    r = _job(tmp_path, RUN_NAME="three", RESUME=str(tmp_path / "bare.tgz"))
    assert r.returncode == 1 and "holds no <dir>/config.json" in r.stdout and not (tmp_path / "runs/three").exists()


def test_unnamed_carry_is_only_for_a_job_without_run_name(tmp_path):
    carry = tmp_path / ".carry"
    carry.mkdir()
    (carry / "run.tgz.aa").write_bytes(_pack(tmp_path / "c.tgz", "stage1").read_bytes())
    assert _job(tmp_path, RUN_NAME="named").returncode == 0
    assert not (tmp_path / "runs/named").exists()  # a named job does not take the unnamed carry
    assert _job(tmp_path).returncode == 0
    assert (tmp_path / "runs/stage1/config.json").is_file()


def test_cpu_eval_rejects_bad_arguments_before_running_anything(tmp_path):
    script = str(EXPERIMENTS / "cpu_eval.sh")
    r = subprocess.run(["bash", script], capture_output=True, text=True)
    assert r.returncode == 2 and "usage:" in r.stderr
    r = subprocess.run(["bash", script, str(tmp_path / "missing.npz"), str(tmp_path / "out")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "missing.npz does not exist" in r.stderr
    assert not (tmp_path / "out").exists()  # nothing written


_STUB_PYTHON = r'''#!/usr/bin/env bash
# stands in for python3: logs its arguments; `-m p2p_mjx.cli sweep` leaves a finished two-variant sweep
echo "$*" >> "$STUB_LOG"
case "$*" in
  *" sweep "*)
    for v in base position_log=8; do
      mkdir -p runs/ablation/$v/checkpoints/3
      echo "{}" > runs/ablation/$v/config.json; echo "update" > runs/ablation/$v/metrics.csv
      [ -f runs/ablation/$v/checkpoints/3/state ] || echo x > runs/ablation/$v/checkpoints/3/state
    done
    echo "{}" > runs/ablation/sweep.json ;;
  *" export "*) echo npz > "${@: -1}" ;;
esac
'''


def test_ablation_job_passes_its_variants_and_hands_back_one_archive(tmp_path):
    """ABLATION=1 with ABL_VARY / ABL_PARAMS / ABL_INIT / ABL_KEEP: the sweep command the job builds, and
    what comes back (one ablation.tgz with every variant's files, the kept variant's checkpoint apart)."""
    import tarfile
    bindir = tmp_path / "bin"
    bindir.mkdir()
    (bindir / "python3").write_text(_STUB_PYTHON)
    (bindir / "python3").chmod(0o755)
    log = tmp_path / "calls.log"
    r = _job(tmp_path, PATH=f"{bindir}:/usr/bin:/bin", STUB_LOG=str(log), ABLATION="1",
             GIN="cfg/x.gin", ABL_VARY="position_log=4,8 stop=5", ABL_MODE="zip", ABL_PARAMS="A.b=1 C.d=2",
             ABL_INIT=str(_pack(tmp_path / "src.tgz", "whatever")), ABL_KEEP="position_log=8 nosuch base", ABL_MIN="3")
    assert r.returncode == 0, r.stdout + r.stderr
    sweep_call = next(line for line in log.read_text().splitlines() if " sweep " in line).split()
    assert sweep_call[:3] == ["-m", "p2p_mjx.cli", "sweep"]
    args = " ".join(sweep_call[3:])
    assert ("--gin cfg/x.gin --gin_param PPOConfig.num_envs=2048 --gin_param A.b=1 --gin_param C.d=2 "
            "--vary position_log=4,8 --vary stop=5 --mode zip --init_from runs/abl_init/whatever "
            "--run_dir runs/ablation --max_minutes 3") in args
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == ["ablation.tgz.aa", "keep1.tgz.aa", "keep3.tgz.aa"]
    assert "keep1.tgz = position_log=8 (update 3)" in r.stdout and "no checkpoint in runs/ablation/nosuch" in r.stdout
    with tarfile.open(out / "ablation.tgz.aa") as t:
        assert sorted(t.getnames()) == ["base/config.json", "base/metrics.csv", "base/policy.npz",
                                        "position_log=8/config.json", "position_log=8/metrics.csv",
                                        "position_log=8/policy.npz", "sweep.json"]
    with tarfile.open(out / "keep1.tgz.aa") as t:
        assert "position_log=8/checkpoints/3/state" in t.getnames() and "position_log=8/config.json" in t.getnames()
    with tarfile.open(out / "keep3.tgz.aa") as t:
        assert "base/checkpoints/3/state" in t.getnames()
    # a keep that would take what comes back past the hand-back limit is skipped, and said so
    for f in out.iterdir():
        f.unlink()
    (tmp_path / "runs/ablation/base/checkpoints/3/state").write_bytes(os.urandom(3 << 20))  # 3 MiB, incompressible
    r = _job(tmp_path, PATH=f"{bindir}:/usr/bin:/bin", STUB_LOG=str(log), ABLATION="1", ABL_KEEP="position_log=8 base",
             HANDBACK_MIB="16", NO_CACHE_TAR="0")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "note: runs/ablation resumes its saved variants" not in r.stdout  # no ABL_* variables given
    assert sorted(p.name for p in out.iterdir()) == ["ablation.tgz.aa", "keep1.tgz.aa"]  # 16 - 14 MiB: base is too big
    assert "ABL_KEEP: base not packed" in r.stdout
    r = _job(tmp_path, PATH=f"{bindir}:/usr/bin:/bin", STUB_LOG=str(log), ABLATION="1", ABL_VARY="stop=1")
    assert "note: runs/ablation resumes its saved variants; ABL_INIT/ABL_VARY" in r.stdout
    # a bad ABL_INIT stops the job before the sweep
    (tmp_path / "runs/ablation/sweep.json").unlink()
    log.unlink()
    r = _job(tmp_path, PATH=f"{bindir}:/usr/bin:/bin", STUB_LOG=str(log), ABLATION="1",
             ABL_INIT=str(_pack(tmp_path / "bare.tgz", None)))
    assert r.returncode == 1 and "holds no <dir>/config.json" in r.stdout
    assert not log.exists() or " sweep " not in log.read_text()


_TRAIN_STUB = r'''#!/usr/bin/env bash
# stands in for python3: logs its arguments; `train` writes checkpoints $STUB_UPDATES (and a config.json) into its --run_dir,
# `export --steps` one file per update into its --out folder, a plain `export` its --out file
echo "$*" >> "$STUB_LOG"
args=("$@"); out=; rd=; steps=; mode=
for ((i = 0; i < ${#args[@]}; i++)); do
  case "${args[i]}" in
    --out) out=${args[i+1]}; mode= ;; --run_dir) rd=${args[i+1]}; mode= ;; --steps) mode=steps ;; --*) mode= ;;
    *) [ "$mode" = steps ] && steps="$steps ${args[i]}" ;;
  esac
done
case "$*" in
  *" train "*) for u in $STUB_UPDATES; do mkdir -p $rd/checkpoints/$u; echo x > $rd/checkpoints/$u/state; done
               echo update > $rd/metrics.csv; [ -f $rd/config.json ] || echo {} > $rd/config.json ;;
  *" export "*) if [ -n "$steps" ]; then mkdir -p $out; [ -n "${STUB_FAIL_EXPORT:-}" ] && exit 1
                  for u in $steps; do head -c "${STUB_NPZ_BYTES:-8}" /dev/urandom > $out/policy_u$u.npz; done
                else echo npz > "$out"; fi ;;
esac
'''


def test_job_export_every_hands_back_this_jobs_checkpoints_at_multiples(tmp_path):
    """EXPORT_EVERY=100 on a run resumed at 100 that trains to 300 (checkpoints every 50): every
    checkpoint kept, and the exports of 200 only (100 is the start, 150 and 250 no multiples, 300 the
    last: policy.npz) in exports.tgz; without it neither; past the hand-back limit, or with nothing to
    export, a line says so and no archive comes."""
    import tarfile
    bindir = tmp_path / "bin"
    bindir.mkdir()
    (bindir / "python3").write_text(_TRAIN_STUB)
    (bindir / "python3").chmod(0o755)
    log, out = tmp_path / "calls.log", tmp_path / "out"
    packed = _packed_run(tmp_path / "r.tgz", top="r", updates=(100,))
    env = dict(PATH=f"{bindir}:/usr/bin:/bin", STUB_LOG=str(log), RUN_NAME="r", TRAIN_MIN="1", NO_CACHE_TAR="1",
               STUB_UPDATES="150 200 250 300")
    r = _job(tmp_path, RESUME=str(packed), EXPORT_EVERY="100", **env)
    assert r.returncode == 0, r.stdout + r.stderr
    calls = log.read_text().splitlines()
    assert any(" train --resume " in c and c.endswith("--no_progress --keep_checkpoints 0") for c in calls), calls
    assert "-m p2p_mjx.cli export runs/r --out runs/exports_r --steps 200" in calls
    assert "exports.tgz: updates 200" in r.stdout
    with tarfile.open(out / "exports.tgz.aa") as t:
        assert t.getnames() == ["policy_u200.npz"]
    assert {"policy.npz", "run.tgz.aa", "metrics.csv"} <= {p.name for p in out.iterdir()}

    for f in out.iterdir():
        f.unlink()
    log.unlink()
    r = _job(tmp_path, **{**env, "STUB_UPDATES": "350 400"})  # warm machine, no EXPORT_EVERY
    assert r.returncode == 0 and "--keep_checkpoints" not in log.read_text() and "--steps" not in log.read_text()
    assert not list(out.glob("exports.tgz.*"))
    r = _job(tmp_path, EXPORT_EVERY="1000", **{**env, "STUB_UPDATES": "450 500"})
    assert "EXPORT_EVERY=1000: no checkpoint of this job to export besides the last (500)" in r.stdout
    # warm machine again: only this job's checkpoints after its start (500), the last (650) apart
    r = _job(tmp_path, EXPORT_EVERY="50", **{**env, "STUB_UPDATES": "550 600 650"})
    assert "exports.tgz: updates 550 600" in r.stdout, r.stdout
    # the room: two 3 MiB exports (incompressible) fit 20 MiB, not the 6 left with 14 held for jaxcache
    big = {**env, "STUB_NPZ_BYTES": str(3 << 20), "HANDBACK_MIB": "20"}
    for f in out.iterdir():
        f.unlink()
    r = _job(tmp_path, EXPORT_EVERY="50", **{**big, "STUB_UPDATES": "700 750 800"})
    assert "exports.tgz: updates 700 750" in r.stdout and (out / "exports.tgz.aa").stat().st_size > 6 << 20
    for f in out.iterdir():
        f.unlink()
    r = _job(tmp_path, EXPORT_EVERY="50", **{**big, "NO_CACHE_TAR": "0", "STUB_UPDATES": "850 900 950"})
    assert "exports not handed back" in r.stdout and "(6 MiB, 7 files)" in r.stdout
    assert not list(out.glob("exports.tgz.*"))
    # a failed export is said so, and nothing is handed back for it
    r = _job(tmp_path, EXPORT_EVERY="50", STUB_FAIL_EXPORT="1", **{**env, "STUB_UPDATES": "1000 1050 1100"})
    assert "the export of updates 1000 1050 failed" in r.stdout and not list(out.glob("exports.tgz.*"))
    # a fresh run (INIT, no checkpoints yet): its start is 0
    r = _job(tmp_path, EXPORT_EVERY="50", INIT=str(packed), **{**env, "RUN_NAME": "fresh", "STUB_UPDATES": "50 100"})
    assert "exports.tgz: updates 50" in r.stdout, r.stdout
    r = _job(tmp_path, EXPORT_EVERY="050", **env)
    assert r.returncode == 1 and "EXPORT_EVERY=050: expected a positive whole number" in r.stdout


def test_job_fails_loudly_when_the_run_cannot_be_packed(tmp_path):
    """The packed run is what the next job resumes: a split that fails ends the job with rc 1 and a
    line naming the run, before the export; an OUT that does not exist yet is made; no OUT, an error."""
    bindir = tmp_path / "bin"
    bindir.mkdir()
    (bindir / "python3").write_text(_TRAIN_STUB)
    (bindir / "split").write_text("#!/usr/bin/env bash\ncat > /dev/null; exit 1\n")
    for f in ("python3", "split"):
        (bindir / f).chmod(0o755)
    log = tmp_path / "calls.log"
    packed = _packed_run(tmp_path / "r.tgz", top="r", updates=(100,))
    env = dict(PATH=f"{bindir}:/usr/bin:/bin", STUB_LOG=str(log), RUN_NAME="r", TRAIN_MIN="1", NO_CACHE_TAR="1",
               STUB_UPDATES="150", RESUME=str(packed))
    r = _job(tmp_path, **env)
    assert r.returncode == 1 and "packing runs/r (update 150) into" in r.stdout and "failed" in r.stdout, r.stdout
    assert " export " not in log.read_text()
    (bindir / "split").unlink()  # the real split; OUT a folder not made yet
    r = _job(tmp_path, **{**env, "OUT": str(tmp_path / "new/out"), "STUB_UPDATES": "200"})
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "new/out/run.tgz.aa").stat().st_size > 0
    r = subprocess.run(["bash", str(EXPERIMENTS / "gpu_job.sh")], cwd=tmp_path, capture_output=True, text=True,
                       env={"PATH": "/usr/bin:/bin", "SKIP_INSTALL": "1"})
    assert r.returncode == 1 and "OUT: the folder the job hands back" in r.stderr


def test_progress_profile_reads_a_slow_walk(tmp_path):
    """Two robots that walk along x at a constant share of the commanded speed (1.0 over 0.5 m, 0.7 over
    1 m) and stop with the period: length-weighted progress (0.5 + 0.7) / 1.5 = 0.8 at the period's end
    and at rest, a quarter of it at each quarter period. A third robot fell (left out, like its
    errors), and a fourth was scored but its trajectory not kept (eval single keeps the first ones)."""
    pp = _load("progress_profile")
    n_t, s, e, rest, kept, n = 200, 10, 110, 150, 3, 4
    traj = {"traj_pose": np.zeros((kept, n_t, 3), np.float32), "traj_p_end": np.zeros((kept, n_t, 2), np.float32),
            "score_moving": np.ones((n, 1), bool), "score_fell": np.array([[False], [False], [True], [False]]),
            "Ts": np.ones((n, 1), np.float32), "score_i_start": np.full((n, 1), s),
            "score_i_end": np.full((n, 1), e), "score_i_rest": np.full((n, 1), rest),
            "xis": np.zeros((n, 1, 3), np.float32), "score_err_rest": np.zeros((n, 1, 3))}
    k = np.arange(n_t)
    for r, (length, share) in enumerate(((0.5, 1.0), (1.0, 0.7), (2.0, 0.1), (0.8, 0.75))):
        if r < kept:
            traj["traj_pose"][r, :, 0] = share * length * np.clip((k - s) / (e - s), 0, 1)
            traj["traj_p_end"][r, s:e] = (length, 0.0)
        traj["xis"][r, 0] = (length, 0.0, 0.0)
        traj["score_err_rest"][r, 0] = ((share - 1.0) * length, 0.0, 0.0)
    g = pp.profile(traj)[1.0]
    assert g["n"] == 2 and g["length"] == pytest.approx(0.75)
    np.testing.assert_allclose(g["progress"], [0.2, 0.4, 0.6, 0.8], atol=1e-6)
    assert g["rest"] == pytest.approx(0.8)
    # errors -0, -0.3, -0.2 at commands 0.5, 1, 0.8 (the fallen robot's -1.8 at 2 m left out)
    slope, offset = pp.error_slopes(traj)["x"]
    fit = np.polyfit([0.5, 1.0, 0.8], [0.0, -0.3, -0.2], 1)
    assert (slope, offset) == pytest.approx(tuple(fit), abs=1e-6)
    assert np.isnan(pp.error_slopes(traj)["y"][0])  # no spread in the y commands


def test_command_gain_probe_summary():
    """Two robots, the move's period ending at step 14 for both: one 0.9 s move of 1 m along x that
    covers 0.6 m, one 1.8 s move of 0.5 m to the robot's left started facing +y (yaw pi/2, so the
    world displacement is -x) that covers 0.25 m. Rewards: 1.0 and 0.5 per moving step (steps 5-14),
    split 0.2 / 0.5 / 0.3 into a tracking, a gait and another term; the second robot falls later."""
    cg = _load("command_gain_probe")
    n_t, stand, end = 20, 5, 14
    k = np.arange(n_t)
    ramp = np.clip((k - (stand - 1)) / (end - (stand - 1)), 0, 1)
    pos = np.zeros((2, n_t, 2))
    pos[0, :, 0], pos[1, :, 0] = 0.6 * ramp, -0.25 * ramp
    quat = np.zeros((2, n_t, 4))
    quat[0, :, 0] = 1.0
    quat[1, :, 0], quat[1, :, 3] = np.cos(np.pi / 4), np.sin(np.pi / 4)
    count = np.zeros((2, n_t)); count[:, end] = 1
    total = np.where(k[None] >= stand, np.array([[1.0], [0.5]]), 7.0)  # 7 while standing: must not count
    total[:, end + 1:] = 3.0  # after the period's end: must not count either
    L = {"move_end/count": count, "move_end/position": count * np.array([[0.4], [0.25]]),
         "move_end/heading": count * np.array([[0.05], [0.1]]), "standing": np.broadcast_to(k < stand, (2, n_t)) * 1.0,
         "fell": np.zeros((2, n_t)), "pos": pos, "quat": quat, "total": total,
         "terms": {"position": 0.2 * total, "contact_pattern": 0.5 * total, "torque": 0.3 * total}}
    L["fell"][1, 18] = 1
    xis = np.array([[1.0, 0.0, 0.0], [0.0, 0.5, 0.0]], np.float32)
    s = cg.summarize(L, xis, np.array([0.9, 1.8], np.float32), stand)
    assert s["reward_total"] == pytest.approx(0.75)  # (10 x 1 + 10 x 0.5) / 20
    assert (s["reward_tracking"], s["reward_gait"], s["reward_other"]) == pytest.approx((0.15, 0.375, 0.225))
    assert s["fell"] == pytest.approx(0.5)
    # per group: each robot's own moving steps, 1.0 and 0.5 (not the pooled 0.75)
    assert s["0.9"] == pytest.approx({"position": 0.4, "heading": 0.05, "progress": 0.6, "reward": 1.0})
    assert s["1.8"] == pytest.approx({"position": 0.25, "heading": 0.1, "progress": 0.5, "reward": 0.5})
    assert np.isnan(s["3.6"]["position"]) and np.isnan(s["3.6"]["reward"])
    base = {"position": 4.0, "velocity": 6.0}
    assert cg.parse_rescore("position=8,velocity=0.5", base) == {"position": 8.0, "velocity": 0.5}
    for bad in ("bogus=1", "position", "position=x"):
        with pytest.raises(ValueError, match="--rescore"):
            cg.parse_rescore(bad, base)


def _packed_run(path, top="hold", updates=(1234,), config=True):
    """A gzip tar shaped like gpu_job.sh's run.tgz: <top>/config.json, <top>/checkpoints/<update>/state."""
    import tarfile
    src = path.parent / f"src_{path.name}"
    if config:
        (src / top).mkdir(parents=True)
        (src / top / "config.json").write_text("{}")
    for u in updates:
        (src / top / "checkpoints" / str(u)).mkdir(parents=True)
        (src / top / "checkpoints" / str(u) / "state").write_bytes(b"\0" * 100)
    with tarfile.open(path, "w:gz") as t:
        t.add(src / top, arcname=top)
    return path


def test_keep_checkpoint_commits_the_handed_back_run_in_place_of_the_old_one(tmp_path):
    dest = tmp_path / "checkpoints"
    dest.mkdir()
    (dest / "old_u2646.tgz").write_bytes(b"old")
    blob = _packed_run(tmp_path / "run.tgz").read_bytes()
    (tmp_path / "run.tgz.aa").write_bytes(blob[:50])  # split like the hand-back's pieces
    (tmp_path / "run.tgz.ab").write_bytes(blob[50:])
    script = str(EXPERIMENTS / "keep_checkpoint.py")
    r = subprocess.run(["python3", script, str(tmp_path / "run.tgz.aa"), str(tmp_path / "run.tgz.ab"),
                        "--name", "hold", "--dest", str(dest)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in dest.iterdir()) == ["hold_u1234.tgz"]
    assert (dest / "hold_u1234.tgz").read_bytes() == blob
    assert "removed" in r.stdout and "sha256" in r.stdout
    # bad inputs: one clear line each, nothing written
    for bad, why in ((_packed_run(tmp_path / "noconf.tgz", config=False), "config.json missing"),
                     (_packed_run(tmp_path / "two.tgz", updates=(1, 2)), "expected one checkpoint"),
                     (tmp_path / "run.tgz.ab", "not a gzip tar archive")):
        r = subprocess.run(["python3", script, str(bad), "--name", "x", "--dest", str(dest)],
                           capture_output=True, text=True)
        assert r.returncode == 1 and why in r.stderr and r.stderr.count("\n") == 1, r.stderr
    assert sorted(p.name for p in dest.iterdir()) == ["hold_u1234.tgz"]


def test_falls_by_friction_bands():
    """Six robots at frictions 0.12, 0.15, 0.25, 0.3, 1.0, 3.0 in bands [0.1, 0.2), [0.2, 0.5), [0.5, 3]:
    the first and the fifth fell; the standing ones' errors are averaged per band (0.3 lands in the
    middle band, 3.0 in the closed last one); an evaluation without per-robot lists is refused by name."""
    fb = _load("falls_by_friction")
    res = {"groups": {"0.9": {"fell": [1, 0, 0], "pos_err": [0.5, 0.2, 0.1]},
                      "1.8": {"fell": [0, 1, 0], "pos_err": [0.3, 0.9, 0.4]}}}
    fell, pos = fb.per_robot(res, "m.json")
    assert fell.tolist() == [True, False, False, False, True, False]
    mu = np.array([0.12, 0.15, 0.25, 0.3, 1.0, 3.0])
    rows = fb.band_table(mu, fell, pos, [0.1, 0.2, 0.5, 3.0])
    assert [r[:4] for r in rows] == [(0.1, 0.2, 2, 1), (0.2, 0.5, 2, 0), (0.5, 3.0, 2, 1)]
    assert [r[4] for r in rows] == pytest.approx([0.2, 0.2, 0.4])  # (0.1 + 0.3) / 2 in the middle band
    with pytest.raises(ValueError, match="m.json: no per-robot lists"):
        fb.per_robot({"groups": {"0.9": {"pos_err_mean": 0.1}}}, "m.json")


def test_slim_wheels_drops_mjx_test_data_and_keeps_an_installable_wheel(tmp_path):
    """A mujoco_mjx wheel with a module, a *_test.py and a test_data file: the slim one keeps the module
    and its RECORD lists exactly what is left, pip installs it, a second pass changes nothing; a mujoco
    wheel loses mujoco/experimental/ and keeps the rest; a broken wheel is named in a one-line error."""
    import sys
    import zipfile
    folder = tmp_path / "whl"
    folder.mkdir()
    wheel = folder / "mujoco_mjx-9.9.9-py3-none-any.whl"
    info = "mujoco_mjx-9.9.9.dist-info"
    members = {"mujoco/mjx/__init__.py": "X = 1\n", "mujoco/mjx/_src/io_test.py": "pass\n",
               "mujoco/mjx/test_data/model.xml": "<mujoco/>" * 1000,
               f"{info}/METADATA": "Metadata-Version: 2.1\nName: mujoco-mjx\nVersion: 9.9.9\n",
               f"{info}/WHEEL": "Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\nTag: py3-none-any\n"}
    members[f"{info}/RECORD"] = "".join(f"{n},,\n" for n in [*members, f"{info}/RECORD"])
    with zipfile.ZipFile(wheel, "w") as z:
        for n, text in members.items():
            z.writestr(n, text)
    script = str(EXPERIMENTS / "slim_wheels.py")
    r = subprocess.run(["python3", script, str(folder)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    with zipfile.ZipFile(wheel) as z:
        kept = sorted(z.namelist())
        record = [ln.split(",")[0] for ln in z.read(f"{info}/RECORD").decode().splitlines()]
    assert kept == sorted(["mujoco/mjx/__init__.py", f"{info}/METADATA", f"{info}/WHEEL", f"{info}/RECORD"])
    assert sorted(record) == kept
    size = wheel.stat().st_size
    assert subprocess.run(["python3", script, str(folder)], capture_output=True).returncode == 0
    assert wheel.stat().st_size == size
    site = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-deps", "--target",
                        str(site), str(wheel)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (site / "mujoco/mjx/__init__.py").read_text() == "X = 1\n" and not (site / "mujoco/mjx/test_data").exists()
    # the mujoco wheel loses its experimental viewer and keeps the rest
    core = folder / "mujoco-9.9.9-py3-none-any.whl"
    cinfo = "mujoco-9.9.9.dist-info"
    cmembers = {"mujoco/__init__.py": "Y = 2\n", "mujoco/experimental/studio/window.py": "Z = 3\n" * 500,
                "mujoco/rendering/__init__.py": "\n", f"{cinfo}/METADATA": "Metadata-Version: 2.1\nName: mujoco\n"}
    cmembers[f"{cinfo}/RECORD"] = "".join(f"{n},,\n" for n in [*cmembers, f"{cinfo}/RECORD"])
    with zipfile.ZipFile(core, "w") as z:
        for n, text in cmembers.items():
            z.writestr(n, text)
    r = subprocess.run(["python3", script, str(folder)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "mujoco-9.9.9-py3-none-any.whl: " in r.stdout and wheel.stat().st_size == size
    with zipfile.ZipFile(core) as z:
        ckept = sorted(z.namelist())
        crecord = [ln.split(",")[0] for ln in z.read(f"{cinfo}/RECORD").decode().splitlines()]
    assert ckept == sorted(n for n in cmembers if "/experimental/" not in n) and sorted(crecord) == ckept
    wheel.write_bytes(b"not a zip")
    r = subprocess.run(["python3", script, str(folder)], capture_output=True, text=True)
    assert r.returncode == 1 and "mujoco_mjx-9.9.9-py3-none-any.whl: not a wheel" in r.stderr
    assert r.stderr.count("\n") == 1


def test_falls_by_friction_rebuilds_the_protocols_robots():
    """robot_friction draws what the protocol drew: a run trained with low_friction_fraction is
    evaluated on the paper's range, so its robots are those of the default config; with friction per
    foot, lowest_foot is the lower of each robot's two foot values and the default its feet's mean."""
    import dataclasses
    from p2p_mjx.config import EnvConfig, RandomizationConfig
    fb = _load("falls_by_friction")
    base = fb.robot_friction(EnvConfig(), 0, 8)
    low = EnvConfig(randomization=RandomizationConfig(low_friction_fraction=1.0))
    np.testing.assert_allclose(fb.robot_friction(low, 0, 8), base, rtol=1e-6)
    per_foot = dataclasses.replace(EnvConfig(), randomization=RandomizationConfig(friction_per_foot=True))
    lowest, mean = fb.robot_friction(per_foot, 0, 8, lowest_foot=True), fb.robot_friction(per_foot, 0, 8)
    assert np.all(lowest < mean) and np.all((lowest >= 0.1) & (lowest <= 3.0))
    assert len(np.unique(lowest)) == 8


def test_pair_heldout_pairs_moves_and_refuses_other_scripts(tmp_path):
    """Two moves: base errors (0.3, 0.4) -> 0.5 m and (0, 0.1) m, other (0, 0.2) and (0, 0.1): the
    position differences are -0.3 and 0, mean -0.15 (standard error 0.15); a file of other moves is
    refused by name."""
    import json

    def gap(errs, names=("a", "b")):
        cmds = [{"name": n, "dx": 1.0, "dy": 0.0, "dyaw": 0.0, "duration": T,
                 "cpu": {"x": x, "y": y, "heading": h}} for n, T, (x, y, h) in zip(names, (0.9, 1.8), errs)]
        return json.dumps({"comparison": {"commands": cmds}})
    base, other, odd = tmp_path / "b.json", tmp_path / "o.json", tmp_path / "x.json"
    base.write_text(gap([(0.3, 0.4, 0.1), (0.0, 0.1, -0.2)]))
    other.write_text(gap([(0.0, 0.2, -0.1), (0.0, -0.1, 0.3)]))
    odd.write_text(gap([(0.0, 0.2, 0.1), (0.0, 0.1, 0.2)], names=("a", "c")))
    script = str(EXPERIMENTS / "pair_heldout.py")
    r = subprocess.run(["python3", script, str(base), str(other)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "all 2 moves: position -0.150 (0.150) m, heading +0.050 (0.050) rad" in r.stdout
    assert "0.9 s, 1 moves: position -0.300 m" in r.stdout and "1.8 s, 1 moves: position +0.000 m" in r.stdout
    r = subprocess.run(["python3", script, str(base), str(odd)], capture_output=True, text=True)
    assert r.returncode == 2 and "not the same moves" in r.stderr


def test_pair_falls_pairs_robots_and_refuses_other_sweeps(tmp_path):
    """Four robots at friction 0.1 and two at 0.3: base falls (1, 1, 0, 0 | 0, 0), other (1, 0, 0, 0 |
    1, 0). At 0.1 the differences are (0, -1, 0, 0): -25.0 points, standard error 25.0; at 0.3 (+1, 0):
    +50.0 (50.0); the default pool (0.1, 0.15, 0.2) holds only the four 0.1 robots. A sweep of other
    robots is refused by name, and trajectories.npz reads as its fell.npz copy. --by-move: the 0.1
    moves are 0.5, 1.0 (backward), 1.5 and 2.0 m with |yaw| 0.1-0.4, so the distance tertiles cut at
    1.0 and 1.5 m and base's falls sort into thirds (1 | 1 | 0, 0), forward 1 of 3, yaw halves (1, 1 |
    0, 0)."""
    mu = np.array([0.1] * 4 + [0.3] * 2, np.float32)
    idx = np.array([0] * 4 + [1] * 2)
    xi = np.array([[0.5, 0, 0.1], [-1.0, 0, 0.2], [1.5, 0, 0.3], [2.0, 0, 0.4], [1, 0, 0.1], [1, 0, 0.2]],
                  np.float32)
    base, other, odd = (tmp_path / n for n in ("b", "o", "x"))
    for d, fell in ((base, [1, 1, 0, 0, 0, 0]), (other, [1, 0, 0, 0, 1, 0])):
        d.mkdir()
        score = np.zeros((6, 6), bool)
        score[:, 0] = fell
        np.savez(d / "trajectories.npz", score_fell=score, sweep_index=idx, mu=mu, xis=xi[:, None])
    odd.mkdir()
    np.savez(odd / "fell.npz", fell=np.zeros(6, bool), sweep_index=idx, mu=mu * 2, xi=xi)
    script = str(EXPERIMENTS / "pair_falls.py")
    r = subprocess.run(["python3", script, str(base), str(other), "--write-fell"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "friction 0.1: 4 robots, fell 1 against 2, -25.0 (25.0)" in r.stdout
    assert "friction 0.3: 2 robots, fell 1 against 0, +50.0 (50.0)" in r.stdout
    assert "pooled 0.1 0.15 0.2: 4 robots, fell 1 against 2, -25.0 (25.0) [-1.0 se]" in r.stdout
    (other / "trajectories.npz").unlink()  # now read from the fell.npz just written
    r2 = subprocess.run(["python3", script, str(base), str(other)], capture_output=True, text=True)
    assert r2.returncode == 0 and r2.stdout == r.stdout
    r = subprocess.run(["python3", script, str(base), "--by-move"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert ("friction 0.1: xy < 1.00 m 1.00 (1), xy 1.00-1.50 m 1.00 (1), xy >= 1.50 m 0.00 (2), "
            "forward 0.33 (3), backward 1.00 (1), |yaw| low 1.00 (2), |yaw| high 0.00 (2)") in r.stdout
    r = subprocess.run(["python3", script, str(base), str(odd)], capture_output=True, text=True)
    assert r.returncode == 2 and "not the same robots" in r.stderr
    r = subprocess.run(["python3", script, str(tmp_path / "none")], capture_output=True, text=True)
    assert r.returncode == 2 and "neither fell.npz nor trajectories.npz" in r.stderr


def test_curve_blocks_means_and_trend(tmp_path, capsys):
    """Rows every 10 updates from update 10 (an --init_from run's numbering shifted) in blocks of 300
    updates (10-300, 310-600, ...): values m + 0.005 at odd u/10 and m - 0.005 at even, block means m =
    0.20, 0.19, 0.18, 0.19. The row at 320 (a minus) is blank, so block 1's mean is 0.19 + 0.005 / 29;
    a last row at 1211 opens a fifth block, blank for the position (dropped) but not for `fell`, where
    its one row against the median block's 30 marks it sparse and leaves it out of the fit.
    Trend of the four means at centres 0.15, 0.45, 0.75, 1.05 (thousands of updates), by hand: Sxx =
    0.45, Sxy = -0.006, slope -0.006 / 0.45 per 1000 updates; residuals 0.004, -0.002, -0.008, 0.006,
    s^2 = 120e-6 / 2, SE = sqrt(60e-6 / 0.45)."""
    cb = _load("curve_blocks")
    means = (0.20, 0.19, 0.18, 0.19)
    rows, u, v = ["update,stop_end/position,fell"], [], []
    for x in range(10, 1210, 10):
        val = means[(x - 10) // 300] + (0.005 if (x // 10) % 2 else -0.005)
        rows.append(f"{x},{'' if x == 320 else val},{0.001 if x < 1000 else 0.002}")
        u.append(x), v.append(np.nan if x == 320 else val)
    rows.append("1211,,0.05")
    (tmp_path / "metrics.csv").write_text("\n".join(rows) + "\n")
    s, m, n = cb.block_means(np.array(u + [1211.0]), np.array(v + [np.nan]), 300)
    np.testing.assert_allclose(s, [0, 300, 600, 900])
    np.testing.assert_allclose(m, [0.20, 0.19 + 0.005 / 29, 0.18, 0.19], atol=1e-12)
    assert n.tolist() == [30, 29, 30, 30] and not cb.sparse(n).any()
    assert cb.sparse(np.array([30, 30, 30, 30, 15, 14, 1])).tolist() == [False] * 5 + [True, True]  # half of 30
    slope, se = cb.trend(s, np.array(means), 300)
    assert slope == pytest.approx(-0.006 / 0.45, rel=1e-9) and se == pytest.approx((60e-6 / 0.45) ** 0.5, rel=1e-9)
    assert all(np.isnan(cb.trend(s[:2], np.array(means[:2]), 300)))
    # fell: 0.001 up to update 990, 0.002 from 1000 (block 3: rows 910-990 and 1000-1200, 9 and 21), then
    # the sparse 0.05: block means 0.001, 0.001, 0.001, (9 * 0.001 + 21 * 0.002) / 30 = 0.0017, and 0.05*
    # out of the fit. Slope of (0.001, 0.001, 0.001, 0.0017) at 0.15-1.05: Sxy = 0.45 * 0.0007 = 0.000315,
    # slope 0.0007 per 1000 updates; residuals 0.00014, -0.00007, -0.00028, 0.00021, SE = sqrt(1.47e-7 / 2 / 0.45)
    assert cb.main([str(tmp_path), "--keys", "fell"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[:2] == [f"{tmp_path}: updates 10-1211, blocks of 300", "  fell: 0:0.001 300:0.001 600:0.001 900:0.0017 1200:0.05*"]
    se_fell = (1.47e-7 / 2 / 0.45) ** 0.5
    assert out[2] == f"    slope +0.0007 per 1000 updates (SE {se_fell:.2g}) (* 1200: 1 row; left out)"
    assert out[3] == "    rows: min 0.001, median 0.001, max 0.05; 81.8 % at the min"  # 99 of 121 rows
    # the position's 119 finite rows: 0.175 x 15 (block 2's minus rows), 0.185 x 44 (block 2 plus, block 1
    # minus but the blank one, block 3 minus), 0.195 x 45, 0.205 x 15: the 60th is 0.195; 15 / 119 at the min
    assert cb.row_summary(np.array(v + [np.nan])) == "    rows: min 0.175, median 0.195, max 0.205; 12.6 % at the min"
    assert cb.row_summary(np.array([np.nan])) == "    rows: no finite value"
    with pytest.raises(SystemExit, match="no column 'nope'"):
        cb.main([str(tmp_path), "--keys", "nope"])
    with pytest.raises(SystemExit, match="no metrics.csv"):
        cb.main([str(tmp_path / "missing")])
    with pytest.raises(ValueError, match="block must be >= 1"):
        cb.block_means(np.array(u, float), np.array(v), 0)


def test_make_heldout_script_draws_inside_the_trained_ranges(tmp_path):
    """2 moves per duration, shuffled, each followed by its stand; displacements cut towards zero to 3
    decimals (by hand: 0.30033 -> 0.3, -0.18009 -> -0.18, 1.2019 -> 1.201), inside range x duration;
    the same seed gives the same file, another seed another; an existing --out is kept."""
    import json
    from p2p_mjx.config import EnvConfig
    from p2p_mjx.sim2sim import load_script
    mh = _load("make_heldout_script")
    assert (mh.cut3(0.30033), mh.cut3(-0.18009), mh.cut3(1.2019), mh.cut3(-0.0004)) == (0.3, -0.18, 1.201, 0.0)
    doc = mh.make_script(seed=7, per_duration=2)
    moves, stands = doc["commands"][0::2], doc["commands"][1::2]
    assert sorted(m["duration"] for m in moves) == [0.9, 0.9, 1.8, 1.8, 2.7, 2.7, 3.6, 3.6]
    assert stands == [{"stand": 1.8}] * 8 and [m["name"] for m in moves] == [f"p2p{i:02d}" for i in range(8)]
    cc = EnvConfig().commands
    for m in moves:
        T = m["duration"]
        for f, (lo, hi) in (("dx", cc.vx_range), ("dy", cc.vy_range), ("dyaw", cc.wz_range)):
            assert lo * T <= m[f] <= hi * T and round(m[f], 3) == m[f]
    assert mh.make_script(seed=7, per_duration=2) == doc and mh.make_script(seed=8, per_duration=2) != doc
    out = tmp_path / "s.json"
    assert mh.main(["--seed", "7", "--per-duration", "2", "--out", str(out)]) == 0
    assert json.loads(out.read_text()) == doc and len(load_script(out).commands) == 16
    assert not load_script(out).warnings
    assert mh.main(["--seed", "8", "--out", str(out)]) == 2 and json.loads(out.read_text()) == doc
    assert mh.main(["--seed", "8", "--per-duration", "0", "--out", str(tmp_path / "t.json")]) == 2
    assert mh.main(["--seed", "8", "--durations", "1.0", "--out", str(tmp_path / "t.json")]) == 2
    assert mh.main(["--seed", "8", "--durations", "4.5", "--out", str(tmp_path / "t.json")]) == 2  # untrained
    assert not (tmp_path / "t.json").exists()


def test_pair_heldout_reads_plain_sim2sim_json(tmp_path):
    """A sim2sim.json (no --mjx): stands and the moves a fall left unscored are skipped. Base errors
    (0.3, 0.4) -> 0.5 m and (0, 0.1), other (0, 0.2) and (0, 0.1): -0.15 (0.15) m as in the gap.json
    test; heading 0.1, 0.2 against 0.1, 0.3: +0.05 (0.05) rad."""
    import json

    def run(errs, unscored=False):
        cmds = []
        for n, T, (x, y, h) in zip(("a", "b"), (0.9, 1.8), errs):
            cmds += [{"name": n, "dx": 1.0, "dy": 0.0, "dyaw": 0.0, "duration": T, "standing": False,
                      "error": {"x": x, "y": y, "heading": h}},
                     {"name": "stand", "dx": 0.0, "dy": 0.0, "dyaw": 0.0, "duration": 1.8, "standing": True,
                      "error": {"x": 9.0, "y": 9.0, "heading": 9.0}}]
        if unscored:
            cmds.append({"name": "c", "dx": 1.0, "dy": 0.0, "dyaw": 0.0, "duration": 0.9, "standing": False})
        return json.dumps({"summary": {}, "commands": cmds})
    base, other = tmp_path / "b.json", tmp_path / "o.json"
    base.write_text(run([(0.3, 0.4, 0.1), (0.0, 0.1, -0.2)]))
    other.write_text(run([(0.0, 0.2, -0.1), (0.0, -0.1, 0.3)], unscored=True))
    r = subprocess.run(["python3", str(EXPERIMENTS / "pair_heldout.py"), str(base), str(other)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "all 2 moves: position -0.150 (0.150) m, heading +0.050 (0.050) rad" in r.stdout
    (tmp_path / "bad.json").write_text(json.dumps({"commands": [{"name": "a"}]}))
    r = subprocess.run(["python3", str(EXPERIMENTS / "pair_heldout.py"), str(base), str(tmp_path / "bad.json")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "not a sim2sim.json" in r.stderr


def test_pair_heldout_prefix_pairs_a_fallen_rollout_on_the_moves_before_its_fall(tmp_path):
    """Base scored moves a, b, c: (0.3, 0.4) -> 0.5 m, (0, 0.1) -> 0.1 m, (0, 0.3); other fell in c,
    scoring a (0.2 m) and b (0.1 m), heading 0.1, 0.3 against 0.1, 0.2. Refused without --prefix; with
    it paired on a and b: position differences -0.3 and 0, -0.150 (0.150) m, heading +0.050 (0.050) rad,
    said to be the first 2 of 3 moves, the same with the two files swapped (signs flipped). Still
    refused: a rollout whose moves differ, one that scored fewer moves without falling (another script),
    and one that fell with a single move scored (no standard error)."""
    import json

    def run(errs, names=("a", "b", "c"), fell=True):
        cmds = [{"name": n, "dx": 1.0, "dy": 0.0, "dyaw": 0.0, "duration": 0.9, "standing": False}
                for n in names]
        for c, (x, y, h) in zip(cmds, errs):  # the moves after a fall carry no error
            c["error"] = {"x": x, "y": y, "heading": h}
        return json.dumps({"summary": {"fell": fell and len(errs) < len(names)}, "commands": cmds})
    files = {k: tmp_path / f"{k}.json" for k in ("base", "fell", "odd", "short", "one")}
    files["base"].write_text(run([(0.3, 0.4, 0.1), (0.0, 0.1, -0.2), (0.0, 0.3, 0.1)]))
    files["fell"].write_text(run([(0.0, 0.2, -0.1), (0.0, -0.1, 0.3)]))
    files["odd"].write_text(run([(0.0, 0.2, -0.1), (0.0, -0.1, 0.3)], names=("a", "d", "c")))
    files["short"].write_text(run([(0.0, 0.2, -0.1), (0.0, -0.1, 0.3)], fell=False))
    files["one"].write_text(run([(0.0, 0.2, -0.1)]))
    script = str(EXPERIMENTS / "pair_heldout.py")

    def pair(a, b, *flags):
        return subprocess.run(["python3", script, str(files[a]), str(files[b]), *flags], capture_output=True, text=True)
    r = pair("base", "fell")
    assert r.returncode == 2 and "not the same moves" in r.stderr
    r = pair("base", "fell", "--prefix")
    assert r.returncode == 0, r.stderr
    assert "first 2 moves (of 3): position -0.150 (0.150) m, heading +0.050 (0.050) rad" in r.stdout
    r = pair("fell", "base", "--prefix")
    assert r.returncode == 0 and "first 2 moves (of 3): position +0.150 (0.150) m, heading -0.050" in r.stdout
    r = pair("base", "odd", "--prefix")
    assert r.returncode == 2 and "not the same moves" in r.stderr
    r = pair("base", "short", "--prefix")
    assert r.returncode == 2 and "did not fall" in r.stderr
    r = pair("base", "one", "--prefix")
    assert r.returncode == 2 and "at least 2" in r.stderr


def test_eval_export_runs_the_plan_keeps_the_layout_and_skips_what_is_done(tmp_path, monkeypatch, capsys):
    """eval_export's five steps with a stand-in for its subprocesses: each command 'writes' what the real
    one would; each step then removes the outputs the layout drops (trajectories.npz, gap.json and the
    plots, sim2sim.json) and nothing else (a note beside them stays), writes the summaries (gap.json's
    meta and comparison; sim2sim.json without the trace), and pairs against BASE's folder at
    --base-tag with the script each needs (n128 and n1000 by turn, n1000 also by friction); BASE is
    left as it was. A second run skips every step (only the pairings run again); a failing command
    stops the run with 1 and leaves its folder as it is."""
    ee = _load("eval_export")
    run, npz = tmp_path / "run", tmp_path / "p.npz"
    run.mkdir()
    (run / "config.json").write_text("{}")
    npz.write_bytes(b"x")
    base = tmp_path / "base"
    for f in ("robust_friction_u1/fell.npz", "eval_single_u1/metrics.json", "eval_single_n1000_u1/metrics.json",
              "sim_gap_heldout20_u1/gap_summary.json", "heldout_p2p200_s20242_u1/sim2sim_summary.json"):
        (base / f).parent.mkdir(parents=True, exist_ok=True)
        (base / f).write_text("{}")
    before = sorted(str(p.relative_to(base)) for p in base.rglob("*"))
    ran, fail = [], []

    def fake_run(argv, log):
        ran.append(argv)
        if fail and fail[0] in " ".join(argv):
            return 3
        if "--out" in argv:
            d = pathlib.Path(argv[argv.index("--out") + 1])
            d.mkdir(parents=True, exist_ok=True)
            (d / "notes.md").write_text("mine")
            if "robustness" in argv:
                for f in ("metrics.json", "table.md", "robustness_friction.png", "trajectories.npz"):
                    (d / f).write_text("r")
            elif "--mjx" in argv:
                (d / "gap.json").write_text(json.dumps({"meta": 1, "comparison": 2, "mjx": 3, "cpu": 4}))
                for f in ("gap.md", "gap.png", "sim2sim.json", "sim2sim.png"):
                    (d / f).write_text("g")
            else:
                (d / "sim2sim.json").write_text(json.dumps({"commands": [], "summary": 5, "trace": [6]}))
                (d / "sim2sim.png").write_text("p")
        elif argv[1].endswith("pair_falls.py") and "--write-fell" in argv:
            (pathlib.Path(argv[2]) / "fell.npz").write_text("f")
        elif argv[1] == "-c":  # evaluate_export written by evaluate.write
            d = pathlib.Path(argv[-1])
            d.mkdir(parents=True)
            (d / "metrics.json").write_text("{}")
            (d / "table.md").write_text("t")
        return 0

    monkeypatch.setattr(ee, "_run", fake_run)
    out = tmp_path / "out"
    args = [str(run), str(npz), str(out), "--tag", "u2", "--base", str(base), "--base-tag", "u1",
            "--steps", "robust", "n128", "heldout20", "heldout200", "n1000"]
    assert ee.main(args) == 0
    kept = {"robust_friction_u2": ["fell.npz", "metrics.json", "notes.md", "robustness_friction.png", "table.md"],
            "eval_single_u2": ["metrics.json", "table.md"], "eval_single_n1000_u2": ["metrics.json", "table.md"],
            "sim_gap_heldout20_u2": ["gap.md", "gap_summary.json", "notes.md"],
            "heldout_p2p200_s20242_u2": ["notes.md", "sim2sim_summary.json"]}
    assert {d: sorted(p.name for p in (out / d).iterdir()) for d in kept} == kept
    assert json.loads((out / "sim_gap_heldout20_u2/gap_summary.json").read_text()) == {"meta": 1, "comparison": 2}
    assert json.loads((out / "heldout_p2p200_s20242_u2/sim2sim_summary.json").read_text()) == {"commands": [],
                                                                                               "summary": 5}
    pairs = [(pathlib.Path(a[1]).name, a[2:]) for a in ran if "/pair_" in a[1] or a[1].endswith("falls_by_friction.py")]
    bands = ["--by-turn", "0", "0.5", "1", "1.5", "inf"]
    assert pairs == [
        ("pair_falls.py", [str(out / "robust_friction_u2"), "--write-fell"]),
        ("pair_falls.py", [str(base / "robust_friction_u1"), str(out / "robust_friction_u2")]),
        ("pair_evals.py", [str(base / "eval_single_u1/metrics.json"), str(out / "eval_single_u2/metrics.json"), *bands]),
        ("pair_heldout.py", [str(base / "sim_gap_heldout20_u1/gap_summary.json"),
                             str(out / "sim_gap_heldout20_u2/gap_summary.json")]),
        ("pair_heldout.py", [str(base / "heldout_p2p200_s20242_u1/sim2sim_summary.json"),
                             str(out / "heldout_p2p200_s20242_u2/sim2sim_summary.json")]),
        ("pair_evals.py", [str(base / "eval_single_n1000_u1/metrics.json"),
                           str(out / "eval_single_n1000_u2/metrics.json"), *bands]),
        ("falls_by_friction.py", [str(run.resolve()), str(out / "eval_single_n1000_u2/metrics.json")])]
    assert sorted(str(p.relative_to(base)) for p in base.rglob("*")) == before
    log = out / "eval_export_u2.log"  # each step's wall-clock is kept with the outputs
    assert [ln.split(":")[0] for ln in log.read_text().splitlines() if ln.endswith(" s")] == [
        "# robust", "# n128", "# heldout20", "# heldout200", "# n1000"]
    ran.clear()
    assert ee.main(args) == 0
    assert not [a for a in ran if "--out" in a or a[1] == "-c"]  # no evaluation again
    assert capsys.readouterr().out.count("done, skipped") == 5 == log.read_text().count("done, skipped")
    fail.append("heldout_p2p20.json")
    assert ee.main([str(run), str(npz), str(tmp_path / "o2"), "--tag", "u3", "--steps", "heldout20", "n128"]) == 1
    assert "heldout20: command failed" in capsys.readouterr().err and not (tmp_path / "o2/eval_single_u3").exists()


def test_eval_export_writes_repository_paths_relative(tmp_path):
    """The commands run from the repository root, so paths under it go into them (and so into the
    committed outputs' recorded commands and scripts) relative to it; paths elsewhere stay absolute."""
    ee = _load("eval_export")
    root = ee.ROOT
    assert ee._rel(root / "docs/data/x") == "docs/data/x"
    assert ee._rel(tmp_path / "p.npz") == str(tmp_path / "p.npz")
    steps = ee.plan(str(root / "runs/r"), str(tmp_path / "p.npz"), root / "docs/data/d", "u1",
                    ("robust", "heldout200", "n1000"))
    robust, held, n1000 = (list(s.commands[0]) for s in steps)
    assert robust[robust.index("--out") + 1] == "docs/data/d/robust_friction_u1"
    assert robust[robust.index("--policy") + 1] == str(tmp_path / "p.npz")
    assert held[held.index("--commands") + 1] == "experiments/commands/heldout_p2p200_s20242.json"
    assert n1000[-4:] == ["runs/r", str(tmp_path / "p.npz"), "1000", "docs/data/d/eval_single_n1000_u1"]
    pair = steps[2].pair_commands(root / "docs/data/b/eval_single_n1000_u0/metrics.json", root / "docs/data/d",
                                  str(root / "runs/r"))
    assert [c[1:3] for c in pair] == [["experiments/pair_evals.py", "docs/data/b/eval_single_n1000_u0/metrics.json"],
                                      ["experiments/falls_by_friction.py", "runs/r"]]


def test_eval_export_seed1_step_evaluates_a_fresh_draw_and_pairs_as_n1000(tmp_path, monkeypatch):
    """n1000s1 (the fresh draw a pick is confirmed on): its own folder, 1000 robots at seed 1 (its -c code
    run in-process with the evaluation stubbed: evaluate_export gets seed=1, the result goes to the
    folder), paired by turn and by friction as n1000; n1000's code asks for seed 0."""
    ee = _load("eval_export")
    root, pol = ee.ROOT, str(tmp_path / "p.npz")
    seed1, seed0 = ee.plan(str(root / "runs/r"), pol, root / "docs/data/d", "u5", ("n1000s1", "n1000"))
    assert seed1.folder == "eval_single_n1000_seed1_u5"
    from p2p_mjx import evaluate, sweep
    for step, seed in ((seed1, 1), (seed0, 0)):
        calls, cmd = [], list(step.commands[0])
        monkeypatch.setattr(sweep, "evaluate_export",
                            lambda run, npz, n_per_group, seed=0: calls.append((run, npz, n_per_group, seed)) or "R")
        monkeypatch.setattr(evaluate, "write", lambda res, out: calls.append((res, out)))
        monkeypatch.setattr(sys, "argv", ["-c", *cmd[3:]])
        exec(cmd[2], {})
        assert calls == [("runs/r", pol, 1000, seed), ("R", f"docs/data/d/{step.folder}")]
    pair = seed1.pair_commands(root / "docs/data/b/shipped/metrics.json", root / "docs/data/d", str(root / "runs/r"))
    assert [c[1:4] for c in pair] == [
        ["experiments/pair_evals.py", "docs/data/b/shipped/metrics.json", "docs/data/d/eval_single_n1000_seed1_u5/metrics.json"],
        ["experiments/falls_by_friction.py", "runs/r", "docs/data/d/eval_single_n1000_seed1_u5/metrics.json"]]


def test_eval_export_refuses_bad_input_by_name(tmp_path, capsys):
    ee = _load("eval_export")
    run, npz = tmp_path / "run", tmp_path / "p.npz"
    run.mkdir()
    o = str(tmp_path / "o")
    assert ee.main([str(run), str(npz), o, "--tag", "u1"]) == 2
    assert "run/config.json: no such file (expected RUN/config.json)" in capsys.readouterr().err
    (run / "config.json").write_text("{}")
    npz.write_bytes(b"x")
    assert ee.main([str(run), str(npz), o, "--tag", "u1", "--steps", "n128", "nope"]) == 2
    assert "--steps: unknown ['nope']" in capsys.readouterr().err
    assert ee.main([str(run), str(npz), o, "--tag", "u1", "--base", str(tmp_path)]) == 2
    assert "robust_friction_u1: not a robustness folder with fell.npz" in capsys.readouterr().err
    (tmp_path / "b" / "eval_single_u1").mkdir(parents=True)  # a folder without its metrics.json
    assert ee.main([str(run), str(npz), o, "--tag", "u1", "--steps", "n128", "--pair", f"n128={tmp_path / 'b' / 'eval_single_u1'}"]) == 2
    assert "eval_single_u1/metrics.json: not a metrics.json (the n128 step's base)" in capsys.readouterr().err
    assert ee.main([str(run), str(npz), o, "--tag", "u1", "--steps", "n128", "--pair", "n1000=x"]) == 2
    assert "--pair: step ['n1000'] is not among --steps ['n128']" in capsys.readouterr().err
    assert ee.main([str(run), str(npz), o, "--tag", "u1", "--pair", "n128"]) == 2
    assert "--pair: expected STEP=PATH" in capsys.readouterr().err
    assert ee.main([str(run), str(npz), o, "--tag", "u1", "--base-tag", "u0"]) == 2
    assert "--base-tag: given without --base" in capsys.readouterr().err
    (tmp_path / "b" / "eval_single_u1" / "metrics.json").write_text("{}")
    assert ee.main([str(run), str(npz), str(tmp_path / "b"), "--tag", "u1", "--steps", "n128", "--base",
                    str(tmp_path / "b")]) == 2
    assert "OUT's folder is the base's" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # nothing written
    (tmp_path / "gap.json").write_text(json.dumps({"meta": 1}))
    with pytest.raises(ValueError, match="no \\['comparison'\\]"):
        ee.write_summary("gap", tmp_path)


def test_average_exports_means_the_layers_and_refuses_another_normalizer(tmp_path, capsys):
    """The soup of two exports is the plain mean of their layers and action std, every other array
    kept; exports with different normalizers or shapes, files that are not exports, or a single input
    are refused by name, nothing written."""
    mod = _load("average_exports")
    shipped = EXPERIMENTS / "policies" / "azureloong_p2p.npz"
    with np.load(shipped, allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    b = dict(a, w0=a["w0"] + np.float32(1.0), b2=a["b2"] - np.float32(0.5), w3=a["w3"] * np.float32(3.0),
             action_std=a["action_std"] * 3.0)
    pa, pb = tmp_path / "a.npz", tmp_path / "b.npz"
    np.savez(pa, **a)
    np.savez(pb, **b)
    out = tmp_path / "soup.npz"
    assert mod.main([str(pa), str(pb), "--out", str(out)]) == 0
    with np.load(out, allow_pickle=False) as z:
        s = {k: z[k] for k in z.files}
    np.testing.assert_allclose(s["w0"], a["w0"] + 0.5, atol=1e-6)
    np.testing.assert_allclose(s["b2"], a["b2"] - 0.25, atol=1e-6)
    np.testing.assert_allclose(s["w3"], a["w3"] * 2.0, rtol=1e-6)
    np.testing.assert_allclose(s["action_std"], a["action_std"] * 2.0, rtol=1e-12)
    assert s["w0"].dtype == np.float32
    assert int(s["checkpoint_update"]) == int(s["checkpoint_env_steps"]) == -1
    np.testing.assert_array_equal(s["w1"], a["w1"])  # equal in both inputs
    np.testing.assert_array_equal(s["obs_mean"], a["obs_mean"])
    assert str(s["config_hash"]) == str(a["config_hash"])
    assert [str(x).split("@")[0] for x in s["averaged_from"]] == [str(pa), str(pb)]
    assert all(len(str(x).split(" ")[1]) == 64 for x in s["averaged_from"])  # sha256 of each input
    # a soup is itself an input: soup + a = (3a + b) / 4 in the shifted layer
    out2 = tmp_path / "soup2.npz"
    assert mod.main([str(out), str(pa), "--out", str(out2)]) == 0
    with np.load(out2, allow_pickle=False) as z:
        np.testing.assert_allclose(z["w0"], a["w0"] + 0.25, atol=1e-6)
        assert [str(x).split("@")[0] for x in z["averaged_from"]] == [str(out), str(pa)]

    bad = tmp_path / "bad.npz"
    pc, pd, junk, npy = (tmp_path / n for n in ("c.npz", "d.npz", "junk.npz", "one.npy"))
    np.savez(pc, **dict(a, obs_mean=a["obs_mean"] + np.float32(0.1)))
    np.savez(pd, **dict(a, w1=a["w1"][:, :-1], b1=a["b1"][:-1], w2=a["w2"][:-1]))
    junk.write_bytes(b"not an archive")
    np.save(npy, a["w0"])
    for other, word in ((pc, "obs_mean"), (pd, "b1 is float32[255]"), (junk, str(junk)), (npy, str(npy))):
        capsys.readouterr()
        assert mod.main([str(pa), str(other), "--out", str(bad)]) == 1
        err = capsys.readouterr().err
        assert word in err and str(other) in err, err
        assert not bad.exists() and not list(tmp_path.glob("*.tmp"))
    assert mod.main([str(pa), "--out", str(bad)]) == 1
    assert "at least two" in capsys.readouterr().err and not bad.exists()


def test_average_exports_allows_named_config_differences_only(tmp_path, capsys):
    """Branches whose configs differ at training-only paths average only where every difference is
    named by --allow-config-difference (a missing key counts); the soup keeps the first's config."""
    mod = _load("average_exports")
    shipped = EXPERIMENTS / "policies" / "azureloong_p2p.npz"
    with np.load(shipped, allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    cfg = json.loads(str(a["config_json"]))
    cfg_b = json.loads(str(a["config_json"]))
    cfg_b["env"]["commands"]["edge_fraction"] = 0.5  # absent from the shipped config: read as its default 0
    cfg_b["env"]["commands"]["correction_target"] = "time_to_go"
    b = dict(a, w0=a["w0"] + np.float32(1.0), config_json=np.str_(json.dumps(cfg_b)), config_hash=np.str_("0" * 16))
    pa, pb, out = tmp_path / "a.npz", tmp_path / "b.npz", tmp_path / "soup.npz"
    np.savez(pa, **a)
    np.savez(pb, **b)
    assert mod.main([str(pa), str(pb), "--out", str(out)]) == 1  # the default: one config only
    assert "config_hash differs" in capsys.readouterr().err and not out.exists()
    assert mod.main([str(pa), str(pb), "--out", str(out), "--allow-config-difference",
                     "env.commands.edge_fraction"]) == 1
    err = capsys.readouterr().err
    assert "['env.commands.correction_target']" in err and str(pb) in err and not out.exists()
    assert mod.main([str(pa), str(pb), "--out", str(out), "--allow-config-difference",
                     "env.commands.edge_fraction", "env.commands.correction_target"]) == 0
    with np.load(out, allow_pickle=False) as z:
        np.testing.assert_allclose(z["w0"], a["w0"] + 0.5, atol=1e-6)
        assert json.loads(str(z["config_json"])) == cfg and str(z["config_hash"]) == str(a["config_hash"])
    # a prefix covers the paths under it; a difference in what the policy reads is still refused
    cfg_c = json.loads(str(a["config_json"]))
    cfg_c["env"]["pd_target_lowpass"] = 0.5
    pc = tmp_path / "c.npz"
    np.savez(pc, **dict(b, config_json=np.str_(json.dumps(cfg_c))))
    out.unlink()
    assert mod.main([str(pa), str(pb), "--out", str(out), "--allow-config-difference", "env.commands"]) == 0
    assert mod.main([str(pa), str(pc), "--out", str(tmp_path / "c_soup.npz"), "--allow-config-difference",
                     "env.commands"]) == 1
    assert "['env.pd_target_lowpass']" in capsys.readouterr().err and not (tmp_path / "c_soup.npz").exists()
    # a field missing from one config reads as its default: the default value there is no difference
    cfg_d = json.loads(str(a["config_json"]))
    cfg_d["env"]["commands"]["observed_command"] = "displacement"
    pdd = tmp_path / "d.npz"
    np.savez(pdd, **dict(a, config_json=np.str_(json.dumps(cfg_d)), config_hash=np.str_("1" * 16)))
    assert mod.main([str(pa), str(pdd), "--out", str(tmp_path / "d_soup.npz"), "--allow-config-difference",
                     "env.commands.edge_fraction"]) == 0
    # a policy that reads u as rates never averages with one that reads displacements, even if named
    cfg_r = json.loads(str(a["config_json"]))
    cfg_r["env"]["commands"]["observed_command"] = "rate"
    pr = tmp_path / "r.npz"
    np.savez(pr, **dict(b, config_json=np.str_(json.dumps(cfg_r))))
    assert mod.main([str(pa), str(pr), "--out", str(tmp_path / "r_soup.npz"), "--allow-config-difference",
                     "env.commands"]) == 1
    err = capsys.readouterr().err
    assert "observed_command" in err and "reads" in err and not (tmp_path / "r_soup.npz").exists()


def test_error_split_separates_the_commands_share_from_the_scatter(tmp_path, capsys):
    """A group whose error is half of every command (err = -0.5 xi: gains 0.5) loses all of it once the
    gain is removed; a group with a constant offset (0.1 m in x, 0.05 rad) and one fallen robot loses
    it to the affine fit, and its signed mean is the offset. An evaluation without signed errors is
    refused by name."""
    es = _load("error_split")
    xi = np.array([[0.2, 0, 0.1], [0.4, 0, -0.2], [-0.2, 0, 0.3], [0.6, 0, 0], [0.0, 0, 0.5], [0.3, 0, -0.1]])
    off = np.tile([0.1, 0.0, 0.05], (6, 1))
    off[2] = [3.0, -1.0, 0.7]  # this robot fell: its error is there, and left out as the protocol does
    res = {"groups": {"0.9": {"displacement": xi.tolist(), "error": (-0.5 * xi).tolist(), "fell": [0.0] * 6},
                      "1.8": {"displacement": xi.tolist(), "error": off.tolist(), "fell": [0, 0, 1, 0, 0, 0]}}}
    s = es.split(res)
    a, b = s["0.9"], s["1.8"]
    # by hand: 0.5 x mean |x| = 0.5 x 1.7 / 6 and 0.5 x mean |heading| = 0.5 x 1.2 / 6; y has no
    # command (gain taken as 1)
    assert a["n"] == 6 and np.allclose(a["gains"], [0.5, 1.0, 0.5])
    assert np.allclose(a["raw"], [1.7 / 12, 0.1]) and np.allclose(a["gain_removed"], 0, atol=1e-12)
    assert np.allclose(a["affine_removed"], 0, atol=1e-12)
    # quarters by |xi_xy| = |x| (0, 0.2, 0.2, 0.3, 0.4, 0.6): edges 0.2, 0.25, 0.375 between them
    assert [round(lo, 3) for lo, *_ in a["by_distance"]] == [0.0, 0.2, 0.25, 0.375]
    # the extremes by rank: x below its 10 % quantile (-0.2, of -0.2 0 0.2 0.3 0.4 0.6: q10 = -0.1) or above
    # its 90 % (0.5): robots 3 and 4, |e| 0.1 + 0.3 of 0.85 in all; heading q10 -0.15, q90 0.4: robots 2
    # and 5, 0.1 + 0.25 of 0.6
    assert np.allclose(a["edge_share"], [0.4 / 0.85, 0.35 / 0.6])
    assert b["n"] == 5 and np.allclose(b["raw"], [0.1, 0.05]) and np.allclose(b["affine_removed"], 0, atol=1e-12)
    assert np.allclose(b["mean_e"], [0.1, 0.0, 0.05]) and np.allclose(b["se_e"], 0, atol=1e-12)
    assert "settle" not in a  # no error_end: no settle table
    # over the settle: robot 1 ends the period 0.3 m and 0.2 rad off and comes to rest 0.1 m / 0.1 rad
    # off (0.2 m closer); robot 2 goes from 0.1 m to 0.1 m (0.1 rad to 0.1 rad): changes (-0.2, 0) m,
    # mean -0.1, se std/sqrt(2) = 0.1; heading (-0.1, 0): -0.05 (0.05)
    c = es.settle_change(np.array([[0.3, 0, 0.2], [0.1, 0, 0.1]]), np.array([[0.1, 0, 0.1], [0, 0.1, -0.1]]))
    assert np.allclose(c["end"], [0.2, 0.15]) and np.allclose(c["rest"], [0.1, 0.1])
    assert np.allclose(c["change"], [-0.1, 0.1, -0.05, 0.05]) and c["closer_1cm"] == 0.5 and c["further_1cm"] == 0.0
    res["groups"]["0.9"]["error_end"] = (-0.5 * xi).tolist()  # as at rest: no change over the settle
    p = tmp_path / "m.json"
    p.write_text(json.dumps(res))
    assert es.main([str(p), "--out", str(tmp_path / "t.md"), "--plot", str(tmp_path / "f" / "e.png")]) == 0
    assert (tmp_path / "f" / "e.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "| 0.9 | 6 | 0.500 / 1.000 / 0.500 | 0.142, 0.000, 0.000 | 0.100, 0.000, 0.000 |" in out
    assert "| 0.9 | 0.142, 0.142, +0.0000 (0.0000) | 0.100, 0.100, +0.0000 (0.0000) | 0.0% / 0.0% |" in out
    assert "\n| 1.8 | 0." not in out.split("Over the settle")[1]  # 1.8 has no error_end
    assert (tmp_path / "t.md").read_text().startswith("| T_c (s) |")
    p.write_text(json.dumps({"groups": {"0.9": {"displacement": xi.tolist(), "pos_err": [0.1] * 6}}}))
    assert es.main([str(p)]) == 2
    err = capsys.readouterr().err
    assert "group 0.9 has no per-robot `error` list" in err and err.count("\n") == 1
    assert es.main([str(tmp_path / "nope.json")]) == 2 and "no such file" in capsys.readouterr().err


def test_scatter_sources_finds_the_parameter_a_drift_follows():
    """200 robots whose x error is 0.1 m x (z-scored base mass) x the commanded x, and whose heading
    error is 0.05 rad x (z-scored delay), y error a little noise: held out, the parameters explain all of
    x and heading and nothing of y, base mass tops the position list, what is left of x is ~0; the
    constant features are dropped, and an evaluation without signed errors is refused by name."""
    ss = _load("scatter_sources")
    rng = np.random.default_rng(0)
    n = 200
    xi = np.c_[rng.uniform(-1, 1.5, n), rng.uniform(-0.8, 0.8, n), rng.uniform(-1, 1, n)]
    feats = {k: np.full(2 * n, 1.0) for k in ss.FEATURES}  # constant: left out
    feats["base_mass"], feats["pd_delay"] = rng.normal(80, 5, 2 * n), rng.integers(0, 21, 2 * n).astype(float)
    feats["com_x"] = rng.normal(0, 0.02, 2 * n)  # varies, explains nothing
    z = lambda v: (v - v.mean()) / v.std()  # noqa: E731
    second = slice(n, 2 * n)  # the second group's robots follow the first group's n in the feature arrays
    err = np.c_[0.1 * z(feats["base_mass"][second]) * xi[:, 0], 0.01 * rng.normal(size=n),
                0.05 * z(feats["pd_delay"][second])]
    fell = np.zeros(n)
    fell[:3] = 1  # left out before the fit
    res = {"groups": {"0.9": {"displacement": xi.tolist(), "error": np.zeros((n, 3)).tolist(), "fell": [0.0] * n},
                      "1.8": {"displacement": xi.tolist(), "error": err.tolist(), "fell": fell.tolist()}}}
    g = ss.explain(res, feats)["1.8"]
    assert g["n"] == n - 3
    # z-scored over the 197 robots the fit sees, not the 200 above: the x law stays linear in the regressors
    assert g["cv_r2"][0] > 0.99 and g["cv_r2"][2] > 0.99 and g["cv_r2"][1] < 0.05
    assert g["top"][0][1] == "base_mass" and {name for _, name in g["top"]} <= {"base_mass", "pd_delay", "com_x"}
    assert g["left"][1] < 0.01 * g["affine"][1] and g["left"][0] < 0.2 * g["affine"][0]  # y noise stays
    assert "| 1.8 | 197 |" in ss.table({"1.8": g})
    with pytest.raises(ValueError, match="group 0.9 has no per-robot `error`"):
        ss.explain({"groups": {"0.9": {"displacement": xi.tolist(), "fell": [0.0] * n}}}, feats, "m.json")
    with pytest.raises(ValueError, match="more robots than the 400 rebuilt"):
        ss.explain({"groups": {str(t): res["groups"]["0.9"] for t in (1, 2, 3)}}, feats, "m.json")
