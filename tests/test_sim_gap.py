"""Sim-to-sim gap (`p2p-mjx sim2sim --mjx`, p2p_mjx/sim_gap.py): the MJX run's scoring on hand-built
poses, the comparison's arithmetic, and one CLI run of both simulators on a short script."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from p2p_mjx import cli, evaluate, sim_gap
from p2p_mjx.config import EnvConfig
from p2p_mjx.sim2sim import _errors, parse_script
from test_sim2sim import write_stand_in_npz
from train_fixtures import tmpdir

DT = 0.1  # hand-built logs: 0.1 s per log step keeps the indices small


def _script():
    return parse_script({"commands": [{"dx": 0.5, "dyaw": math.pi / 2, "duration": 0.9}, {"stand": 0.9},
                                      {"dy": 0.2, "dyaw": 0.5, "duration": 0.9}], "settle": 0.2}, "<t>")


def _poses():
    """Schedule at dt 0.1 after a 0.9 s stand: entries start at steps 9, 18, 27, end 36; + 2 settle."""
    sc = _script()
    sched = evaluate.schedule(np.array([[c.duration for c in sc.commands]]), 0.9, DT)[0]
    assert sched.tolist() == [9, 18, 27, 36]
    pose = np.zeros((38, 3))
    pose[17] = (0.40, 0.05, 0.02)  # move 0's period end
    pose[18:27] = (0.45, 0.0, math.pi / 2)  # through the stand; its end (26): move 0's rest and move 2's start
    pose[35] = (0.30, 0.0, math.pi / 2 + 0.3)  # move 2's period end
    pose[37] = (0.27, 0.01, math.pi / 2 + 0.4)  # after the settle time (the last log index)
    return sc, pose, sched


def test_score_poses_hand_computed():
    sc, pose, sched = _poses()
    r = sim_gap.score_poses(sc, pose, sched, np.zeros(38))
    assert [c["completed"] for c in r] == [True, True, True] and not any(c["fell"] for c in r)
    # move 0: start (0, 0, 0), target (0.5, 0) turned by 90 degrees; rest = the stand's end (0.45, 0, pi/2)
    assert [r[0]["error"][a] for a in ("x", "y", "heading")] == pytest.approx([-0.05, 0.0, 0.0], abs=1e-12)
    want_end = [-0.10, 0.05, 0.02 - math.pi / 2]  # at its period end (0.40, 0.05, 0.02)
    assert [r[0]["error_at_period_end"][a] for a in ("x", "y", "heading")] == pytest.approx(want_end)
    assert r[0]["position_error"] == pytest.approx(0.05)
    # move 2 from (0.45, 0, pi/2): target (0.45 - 0.2, 0) heading pi/2 + 0.5; rest (0.27, 0.01, pi/2 + 0.4)
    # world offset (0.02, 0.01) in the start frame (rotated by -90 degrees): (0.01, -0.02); heading -0.1
    assert [r[2]["error"][a] for a in ("x", "y", "heading")] == pytest.approx([0.01, -0.02, -0.1], abs=1e-12)
    assert r[2]["heading_error"] == pytest.approx(0.1)
    assert r[2]["start"] == pytest.approx([0.45, 0.0, math.pi / 2])


def test_score_poses_falls_follow_sim2sim_rules():
    sc, pose, sched = _poses()
    fell = np.zeros(38)
    fell[30:] = 1  # during move 2: move 0 keeps its rest pose, move 2 is not scored
    r = sim_gap.score_poses(sc, pose, sched, fell)
    assert r[0]["error"]["x"] == pytest.approx(-0.05) and r[2]["fell"] and "error" not in r[2]
    fell = np.zeros(38)
    fell[20:] = 1  # during the stand: move 0 is scored at its period end, the stand fell
    r = sim_gap.score_poses(sc, pose, sched, fell)
    assert [r[0]["error"][a] for a in ("x", "y", "heading")] == pytest.approx([-0.10, 0.05, 0.02 - math.pi / 2])
    assert r[1]["fell"] and not r[1]["completed"] and "start" not in r[2]


def test_compare_is_cpu_minus_mjx_over_moves_scored_in_both():
    def rec(i, e, standing=False):
        r = {"index": i, "name": f"c{i}", "dx": 0.3, "dy": 0.0, "dyaw": 0.0, "duration": 0.9, "standing": standing,
             "steps": 2}
        if e is not None:
            r.update(error=dict(zip(("x", "y", "heading"), e)), position_error=math.hypot(e[0], e[1]),
                     heading_error=abs(e[2]))
        return r
    cpu = {"summary": {"fell": False}, "commands": [rec(0, (-0.3, 0.4, 0.1)), rec(1, None, True), rec(2, (0.1, 0.0, -0.2)),
                                                    rec(3, (0.5, 0.5, 0.5))]}
    mjx = {"summary": {"fell": True}, "commands": [rec(0, (-0.1, 0.0, 0.05)), rec(1, None, True), rec(2, (0.0, 0.0, 0.0)),
                                                   rec(3, None)]}
    g = sim_gap.compare(cpu, mjx)
    s = g["summary"]
    assert [r["index"] for r in g["commands"]] == [0, 2, 3] and s["moves_both"] == 2 and s["mjx_fell"]
    assert g["commands"][0]["gap"] == pytest.approx({"x": -0.2, "y": 0.4, "heading": 0.05})
    assert g["commands"][0]["gap_position_error"] == pytest.approx(0.5 - 0.1)
    assert s["cpu"] == pytest.approx({"abs_x": 0.2, "abs_y": 0.2, "abs_heading": 0.15, "position": 0.3})
    assert s["mjx"] == pytest.approx({"abs_x": 0.05, "abs_y": 0.0, "abs_heading": 0.025, "position": 0.05})
    assert s["gap"]["position"] == pytest.approx(0.25) and s["mean_signed_gap"]["x"] == pytest.approx(-0.05)
    assert "gap" not in g["commands"][2] and "| 3 | c3 |" in sim_gap.format_gap(g)


def test_mjx_config_turns_off_noise_randomization_and_pushes():
    base = EnvConfig()
    import dataclasses
    base = dataclasses.replace(base, randomization=dataclasses.replace(base.randomization, push_velocity=0.5))
    c = sim_gap.mjx_config(base)
    assert not c.noise.enabled and not c.randomization.enabled and c.randomization.push_velocity == 0.0
    assert c.commands == base.commands and c.dt == base.dt


@pytest.fixture(scope="module")
def gap_run():
    # a zero-action policy: the PD holds the default pose, and the robot sinks slowly backward in both
    # simulators (it falls ~2.35 s after the start in both); the script ends at 2.0 s, before that
    d = tmpdir("simgap")
    pol = write_stand_in_npz(d / "zero.npz", scale=0.0, hidden=(32, 32))
    script = d / "s.json"
    script.write_text(json.dumps({"commands": [{"dx": 0.2, "dy": -0.1, "dyaw": 0.3, "duration": 0.9}], "settle": 0.2}))
    assert cli.main(["sim2sim", "--policy", str(pol), "--commands", str(script), "--out", str(d / "out"), "--mjx"]) == 0
    return d / "out"


def test_cli_mjx_writes_the_gap_and_it_is_recomputable(gap_run):
    doc = json.loads((gap_run / "gap.json").read_text())
    cpu = json.loads((gap_run / "sim2sim.json").read_text())
    assert (gap_run / "gap.md").read_text().startswith("# Sim-to-sim gap") and 5_000 < (gap_run / "gap.png").stat().st_size < 250_000
    mjx = doc["mjx"]
    assert not mjx["summary"]["fell"] and not cpu["summary"]["fell"]
    tr = mjx["trace"]  # 100 Hz: the state after each policy step, 0.9 + 0.9 + 0.2 s
    assert len(tr["t"]) == 200 and tr["t"][-1] == pytest.approx(2.0)
    # recomputed from the trace: start = the state after 90 steps (index 89), rest = the last state
    xi = (0.2, -0.1, 0.3)
    start = [tr[k][89] for k in ("x", "y", "yaw")]
    want = _errors(np.array(start), xi, np.array([tr[k][-1] for k in ("x", "y", "yaw")]))
    got = mjx["commands"][0]["error"]
    assert [got[a] for a in want] == pytest.approx(list(want.values()), abs=1e-9)
    assert mjx["commands"][0]["start"] == pytest.approx(start, abs=1e-9)
    row = doc["comparison"]["commands"][0]
    assert row["gap"] == pytest.approx({a: cpu["commands"][0]["error"][a] - got[a] for a in got}, abs=1e-12)
    # both simulators, same physical situation: the gap is centimetres, far below a misaligned script
    # (a sign or frame error would move the error by up to 2 xi: 0.4 m / 0.2 m / 0.6 rad)
    assert abs(row["gap"]["x"]) < 0.08 and abs(row["gap"]["y"]) < 0.08 and abs(row["gap"]["heading"]) < 0.12


def test_results_md_carries_the_gap(gap_run, tmp_path, capsys):
    md = tmp_path / "docs" / "RESULTS.md"
    assert cli.main(["eval", "results", "--gap", str(gap_run), "--results-md", str(md), "--note", "Policy: a stand-in."]) == 0
    text = md.read_text()
    assert text.index("Policy: a stand-in.") < text.index("## Sim-to-sim gap")
    gap_md = (gap_run / "gap.md").read_text()
    assert "## Sim-to-sim gap: MJX env vs CPU MuJoCo 1 kHz" in text and "No evaluation of a default policy yet" in text
    assert gap_md.splitlines()[-1] in text  # the falls line, copied, not recomputed
    assert "](figures/sim2sim_gap.png)" in text and (tmp_path / "docs" / "figures" / "sim2sim_gap.png").is_file()
    capsys.readouterr()
    assert cli.main(["eval", "results", "--gap", str(tmp_path), "--results-md", str(md)]) == 2
    assert "no gap.md" in capsys.readouterr().err
