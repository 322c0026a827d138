"""sweep-report: a hand-written sweep folder (no training) gives the hand-computed table and figures."""
import csv
import json
import pathlib

import pytest

from p2p_mjx import sweep_report
from p2p_mjx.cli import main

ROOT = pathlib.Path(__file__).resolve().parent.parent
COLS = ["update", "env_steps", "move_end/position", "move_end/heading", "stop_end/position", "move_end/progress",
        "fell"]


def _variant(root, name, rows, eval_groups=None):
    d = root / name
    d.mkdir(parents=True)
    with (d / "metrics.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLS)
        w.writerows(rows)
    if eval_groups is not None:
        (d / "eval_single").mkdir()
        (d / "eval_single" / "metrics.json").write_text(json.dumps({"n_per_group": 8, "groups": eval_groups}))


def _group(t, pos, head, fall):
    return {"duration_s": t, "n": 8, "pos_err_mean": pos, "pos_err_std": 0.01, "heading_err_mean": head,
            "heading_err_std": 0.002, "fall_rate": fall}


@pytest.fixture()
def fake_sweep(tmp_path):
    root = tmp_path / "abl"
    # base: last two rows average to position 0.25, heading 0.11; variant b diverged-free, one update fewer
    _variant(root, "position_log=4", [[1, 100, 0.40, 0.20, 0.5, 0.3, 0.01], [2, 200, 0.30, 0.12, 0.4, 0.5, 0.0],
                                      [3, 300, 0.20, 0.10, 0.3, 0.7, 0.0]],
             {"0.9": _group(0.9, 0.2, 0.1, 0.0), "3.6": _group(3.6, 0.3, 0.12, 0.125)})
    _variant(root, "position_log=16", [[1, 100, 0.35, 0.15, 0.3, 0.4, 0.02], [2, 200, 0.15, 0.09, 0.2, 0.9, 0.0]],
             {"0.9": _group(0.9, 0.1, 0.05, 0.0), "3.6": _group(3.6, 0.2, 0.06, 0.0)})
    (root / "sweep.json").write_text(json.dumps({"update": 3, "num_updates": 10, "variants": [
        {"name": "position_log=4", "dir": "position_log=4", "seed": 0, "changed": {}, "diverged_at": None},
        {"name": "position_log=16", "dir": "position_log=16", "seed": 0, "changed": {"position_log": 16.0},
         "diverged_at": None}]}))
    return root


def test_training_summary_is_the_mean_of_the_last_rows(fake_sweep):
    from p2p_mjx import sweep
    s = sweep_report.training_summary(sweep.read_histories(fake_sweep), last=2)
    assert s["position_log=4"]["move_end/position"] == pytest.approx(0.25)  # (0.30 + 0.20) / 2
    assert s["position_log=4"]["move_end/heading"] == pytest.approx(0.11)
    assert s["position_log=4"]["stop_end/position"] == pytest.approx(0.35)  # (0.4 + 0.3) / 2
    assert s["position_log=4"]["updates"] == 3 and s["position_log=4"]["env_steps"] == 300
    assert s["position_log=16"]["move_end/progress"] == pytest.approx(0.65)  # (0.4 + 0.9) / 2
    assert s["position_log=16"]["fell"] == pytest.approx(0.01)


def test_report_writes_table_and_figures(fake_sweep, tmp_path):
    out = tmp_path / "report"
    assert main(["sweep-report", str(fake_sweep), "--out", str(out), "--last", "2"]) == 0
    md = (out / "report.md").read_text()
    assert "| position_log=4 | (base) | 0 | 3 | 300 | 0.25 | 0.11 | 0.35 | 0.6 | 0 |" in md
    assert "| position_log=16 | position_log=16 | 0 | 2 | 200 | 0.25 | 0.12 | 0.25 | 0.65 | 0.01 |" in md
    assert "| position_log=16 | 3.6 | 8 | 0.2000 |" in md  # the evaluation rows
    assert "update 3 of 10" in md and "(8 robots per duration group" in md
    assert (out / "curves.png").stat().st_size > 0 and (out / "errors.png").stat().st_size > 0


def test_report_without_evaluations_and_bad_input(fake_sweep, tmp_path, capsys):
    for v in ("position_log=4", "position_log=16"):
        (fake_sweep / v / "eval_single" / "metrics.json").unlink()
    out = tmp_path / "r2"
    sweep_report.write_report(fake_sweep, out)
    assert "No variant has an evaluation yet" in (out / "report.md").read_text()
    assert not (out / "errors.png").exists()
    assert main(["sweep-report", str(tmp_path / "nowhere"), "--out", str(out)]) == 2
    assert "not a sweep directory" in capsys.readouterr().err
    assert main(["sweep-report", str(fake_sweep), "--out", str(out), "--last", "0"]) == 2
    assert main(["sweep-report", str(fake_sweep), "--out", str(out), "--smooth", "0"]) == 2
    assert "--smooth must be >= 1" in capsys.readouterr().err


def test_results_md_carries_the_ablation(fake_sweep, tmp_path, capsys):
    rep = tmp_path / "report"
    sweep_report.write_report(fake_sweep, rep, last=2, title="Log-term screen", note="Trained by `cmd` on card X.")
    assert (rep / "report.md").read_text().startswith("# Log-term screen\n\nTrained by `cmd` on card X.\n\nSweep ")
    md = tmp_path / "docs" / "RESULTS.md"
    assert main(["eval", "results", "--ablation", str(rep), "--results-md", str(md)]) == 0
    text = md.read_text()
    assert "## Log-term screen" in text and "No evaluation of a default policy yet" in text
    assert "Trained by `cmd` on card X." in text
    assert "| position_log=4 | (base) | 0 | 3 | 300 | 0.25 | 0.11 | 0.35 | 0.6 | 0 |" in text
    links = [l.split("](")[1].rstrip(")") for l in text.splitlines() if l.startswith("![")]
    assert links == ["figures/ablation_curves.png", "figures/ablation_errors.png"]
    assert all((md.parent / l).is_file() for l in links)
    (rep / "errors.png").unlink()
    assert main(["eval", "results", "--ablation", str(rep), "--results-md", str(md)]) == 2
    assert "errors.png: figure linked from" in capsys.readouterr().err
    assert main(["eval", "results", "--ablation", str(tmp_path), "--results-md", str(md)]) == 2
    assert "not the output folder of `p2p-mjx sweep-report`" in capsys.readouterr().err


def _evals(root):
    from p2p_mjx import sweep
    return sweep_report.read_evals(sweep.read_sweep(root))


def test_paired_vs_base_differences_robots_on_the_same_commands(fake_sweep, tmp_path):
    disp = [[0.1, 0.0, 0.0], [0.2, 0.0, 0.0], [0.3, 0.0, 0.0], [0.4, 0.0, 0.0]]

    def per_robot(name, t, pos, head, fell, d=disp):
        p = fake_sweep / name / "eval_single" / "metrics.json"
        m = json.loads(p.read_text())
        m["groups"][t].update(displacement=d, pos_err=pos, heading_err=head, fell=fell)
        p.write_text(json.dumps(m))

    per_robot("position_log=4", "0.9", [0.2, 0.3, 0.4, 9.0], [0.1, 0.1, 0.1, 0.1], [False, False, False, True])
    per_robot("position_log=16", "0.9", [0.1, 0.1, 0.2, 0.1], [0.1, 0.2, 0.3, 0.1], [False, False, False, False])
    # 3.6: other commands than base's, so not paired
    per_robot("position_log=4", "3.6", [0.3] * 4, [0.1] * 4, [False] * 4)
    per_robot("position_log=16", "3.6", [0.2] * 4, [0.1] * 4, [False] * 4, d=[[0.5, 0.0, 0.0]] * 4)
    diffs = sweep_report.paired_vs_base(_evals(fake_sweep), "position_log=4")
    n, dp, sp, dh, sh = diffs["position_log=16"]["0.9"]
    # robot 4 fell under base: left out; pos diffs -0.1, -0.2, -0.2 (mean -1/6, sample std 0.0577), heading 0, .1, .2
    assert n == 3 and dp == pytest.approx(-0.5 / 3) and sp == pytest.approx(0.057735 / 3 ** 0.5, rel=1e-4)
    assert dh == pytest.approx(0.1) and sh == pytest.approx(0.1 / 3 ** 0.5)
    assert set(diffs["position_log=16"]) == {"0.9"}
    out = tmp_path / "paired"
    sweep_report.write_report(fake_sweep, out)
    assert "| position_log=16 | 0.9 | 3 | -0.1667 (0.0333) | +0.1000 (0.0577) |" in (out / "report.md").read_text()


def test_smoothed_is_a_trailing_mean_that_skips_nans():
    rows = [{"a": 1.0, "b": float("nan")}, {"a": 3.0, "b": 2.0}, {"a": 8.0, "b": 4.0}]
    s = sweep_report.smoothed(rows, ["a", "b"], 2)
    assert [r["a"] for r in s] == [1.0, 2.0, 5.5]
    assert s[0]["b"] != s[0]["b"] and [r["b"] for r in s[1:]] == [2.0, 3.0]
    assert sweep_report.smoothed(rows, ["a"], 1)[2]["a"] == 8.0 and rows[1]["a"] == 3.0  # input untouched


def test_evaluate_option_runs_the_missing_evaluations_first(fake_sweep, tmp_path, capsys, monkeypatch):
    from p2p_mjx import sweep
    calls = []
    monkeypatch.setattr(sweep, "evaluate_sweep", lambda d, **kw: calls.append((str(d), kw)) or {"position_log=16": {}})
    out = tmp_path / "rep"
    assert main(["sweep-report", str(fake_sweep), "--out", str(out), "--evaluate", "7"]) == 0
    assert calls == [(str(fake_sweep), {"n_per_group": 7, "skip_evaluated": True})]
    assert "evaluated position_log=16" in capsys.readouterr().out and (out / "report.md").is_file()
    assert main(["sweep-report", str(fake_sweep), "--out", str(out), "--evaluate", "-1"]) == 2
    assert main(["sweep-report", str(fake_sweep), "--out", str(out), "--evaluate", "7", "--smooth", "0"]) == 2
    assert "--evaluate: expected N >= 0" in capsys.readouterr().err and len(calls) == 1  # nothing evaluated
    assert main(["sweep-report", str(tmp_path / "nope"), "--out", str(out), "--evaluate", "7"]) == 2
    assert "not a sweep directory" in capsys.readouterr().err and len(calls) == 1


def test_pair_evals_script_pairs_two_runs_files(tmp_path, capsys):
    import importlib.util
    spec = importlib.util.spec_from_file_location("pair_evals", ROOT / "experiments" / "pair_evals.py")
    pair_evals = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(pair_evals)
    disp = [[0.1, 0.0, 0.0], [0.2, 0.0, 0.0], [0.3, 0.0, 0.0], [0.4, 0.0, 0.0]]

    def metrics(name, pos, head, fell, d=disp, **extra):
        p = tmp_path / name / "metrics.json"
        p.parent.mkdir()
        p.write_text(json.dumps({"groups": {"0.9": dict(displacement=d, pos_err=pos, heading_err=head, fell=fell)},
                                 **extra}))
        return str(p)

    base = metrics("base", [0.2, 0.3, 0.4, 9.0], [0.1] * 4, [0, 0, 0, 1])
    other = metrics("other", [0.1, 0.1, 0.2, 0.1], [0.1, 0.2, 0.3, 0.1], [0, 0, 0, 0])
    moved = metrics("moved", [0.1] * 4, [0.1] * 4, [0] * 4, d=[[0.5, 0.0, 0.0]] * 4)
    assert pair_evals.main([base, other, moved]) == 0
    out = capsys.readouterr().out
    # as above: 3 robots stood in both; position -1/6 (0.0333), heading +0.1 (0.0577)
    assert f"{other}\n  0.9 s: 3 robots, position -0.167 (0.033) m [-5.0 se], heading +0.100 (0.058) rad [+1.7 se]" in out
    # one group pooled: the same 3 robots; falls 0 against 1 of 4, per-robot differences 0, 0, 0, -1
    # (sample std 0.5, so the sum's standard error 0.5 x sqrt(4) = 1)
    assert ("  pooled over 1 group: 3 robots, position -0.1667 (0.0333) m [-5.0 se], heading +0.1000 (0.0577) rad"
            " [+1.7 se]; falls 0 against 1 of 4, -1 (1.0) [-1.0 se]") in out
    assert f"{moved}: nothing paired" in out and "note:" not in out  # no host recorded: no note
    # a base and an other that name different hosts get a note; the same host none
    b2 = metrics("b2", [0.2] * 4, [0.1] * 4, [0] * 4, device="cpu: A")
    same = metrics("same", [0.1] * 4, [0.1] * 4, [0] * 4, device="cpu: A")
    other_cpu = metrics("other_cpu", [0.1] * 4, [0.1] * 4, [0] * 4, device="cpu: B")
    assert pair_evals.main([b2, same, other_cpu]) == 0
    out = capsys.readouterr().out
    assert out.count("note:") == 1 and f"{other_cpu}\n  note: BASE ran on 'cpu: A', this on 'cpu: B'" in out
    with pytest.raises(SystemExit):  # argparse: at least one file to pair
        pair_evals.main([base])
    assert pair_evals.main([base, str(tmp_path / "nope.json")]) == 2
    assert "nope.json: no such file" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text("{not json")
    assert pair_evals.main([base, str(tmp_path / "bad.json")]) == 2
    assert "bad.json: not JSON" in capsys.readouterr().err


def test_paired_pooled_pools_the_matched_groups_and_counts_every_paired_robots_falls():
    def grp(d, pos, head, fell):
        return dict(displacement=[[x, 0.0, 0.0] for x in d], pos_err=pos, heading_err=head, fell=fell)
    evals = {
        "b": {"groups": {"0.9": grp([0.1, 0.2], [0.2, 0.4], [0.1, 0.1], [0, 0]),
                         "1.8": grp([0.3, 0.4], [0.5, 0.5], [0.2, 0.2], [0, 1])}},
        "o": {"groups": {"0.9": grp([0.1, 0.2], [0.1, 0.2], [0.1, 0.3], [0, 0]),
                         "1.8": grp([0.3, 0.4], [0.2, 0.9], [0.2, 0.0], [1, 0]),
                         "2.7": grp([0.5, 0.6], [0.1, 0.1], [0.1, 0.1], [0, 0])}},  # base has no 2.7: not paired
        "x": {"groups": {"0.9": grp([0.9, 0.9], [0.1, 0.1], [0.1, 0.1], [0, 0])}},  # other commands: not paired
    }
    p = sweep_report.paired_pooled(evals, "b")
    assert set(p) == {"o"}
    o = p["o"]
    assert o["groups"] == ["0.9", "1.8"] and o["n"] == 4 and o["fell"] == 1 and o["fell_base"] == 1
    # only the 0.9 robots stood in both: position -0.1, -0.2 (mean -0.15, se 0.0707 / sqrt 2 = 0.05),
    # heading 0, +0.2 (mean 0.1, se 0.1)
    assert o["n_stood"] == 2
    assert o["pos"] == pytest.approx((-0.15, 0.05)) and o["heading"] == pytest.approx((0.1, 0.1))
    # falls: per-robot differences 0, 0, +1, -1: sum 0, sample std sqrt(2/3), se sqrt(2/3) x sqrt(4)
    assert o["falls"] == pytest.approx((0.0, (2 / 3) ** 0.5 * 2))
    # the per-group table skips 1.8 (no robot stood in both) but the pooled falls count it
    assert set(sweep_report.paired_vs_base(evals, "b")["o"]) == {"0.9"}
    # only 1.8 paired and no robot stood in both: no position difference, the falls still counted
    only = sweep_report.paired_pooled({"b": evals["b"], "o": {"groups": {"1.8": evals["o"]["groups"]["1.8"]}}}, "b")["o"]
    assert only["n_stood"] == 0 and all(v != v for v in (*only["pos"], *only["heading"]))  # NaN
    assert only["falls"] == pytest.approx((0.0, 2 ** 0.5 * 2 ** 0.5))  # differences +1, -1: std sqrt 2, x sqrt 2


def test_paired_by_turn_splits_the_pooled_differences_by_commanded_turn():
    """Six robots turning 0.1, -0.4, 0.6, -0.9, 1.0 and 0.2 rad (the bands take |dyaw|); base's fourth
    fell and the other's sixth, so both are left out. With bands [0, 0.5) and [0.5, 1.0] (the last
    closed, so 1.0 is in it) the heading differences are +0.1, +0.3 (mean 0.2, se std 0.1414 / sqrt 2 =
    0.1) and -0.2, 0.0 (mean -0.1, se 0.1); the position differences 0.05 each in the first band. With a
    third edge at 2.0 the 1.0-rad robot moves to the last band, leaving one robot in [0.5, 1.0) and one
    in [1.0, 2.0]: NaN for both."""
    def grp(pos, head, fell):
        return dict(displacement=[[0.3, 0.0, y] for y in (0.1, -0.4, 0.6, -0.9, 1.0, 0.2)], pos_err=pos,
                    heading_err=head, fell=fell)
    evals = {"base": {"groups": {"0.9": grp([0.1] * 6, [0.2, 0.1, 0.5, 0.3, 0.4, 0.1], [0, 0, 0, 1, 0, 0])}},
             "other": {"groups": {"0.9": grp([0.15, 0.15, 0.1, 0.1, 0.1, 0.9], [0.3, 0.4, 0.3, 0.3, 0.4, 0.9],
                                             [0, 0, 0, 0, 0, 1])}}}
    (lo1, hi1, n1, p1, h1), (lo2, hi2, n2, p2, h2) = sweep_report.paired_by_turn(evals, "base", [0, 0.5, 1.0])["other"]
    assert (lo1, hi1, n1, lo2, hi2, n2) == (0.0, 0.5, 2, 0.5, 1.0, 2)
    assert h1 == pytest.approx((0.2, 0.1)) and h2 == pytest.approx((-0.1, 0.1))
    assert p1 == pytest.approx((0.05, 0.0), abs=1e-12)
    rows = sweep_report.paired_by_turn(evals, "base", [0, 0.5, 1.0, 2.0])["other"]
    assert [r[2] for r in rows] == [2, 1, 1]
    assert all(x != x for r in rows[1:] for x in (*r[3], *r[4]))  # NaN: fewer than 2 robots
    assert [r[2] for r in sweep_report.paired_by_turn(evals, "base", [0.05, 0.5, float("inf")])["other"]] == [2, 2]
    with pytest.raises(ValueError, match="at least two increasing edges"):
        sweep_report.paired_by_turn(evals, "base", [0.5, 0.5])


def test_pair_evals_script_prints_the_turn_bands(tmp_path, capsys):
    import importlib.util
    spec = importlib.util.spec_from_file_location("pair_evals", ROOT / "experiments" / "pair_evals.py")
    pair_evals = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(pair_evals)
    disp = [[0.3, 0.0, 0.1], [0.3, 0.0, 0.2], [0.3, 0.0, 0.8], [0.3, 0.0, 0.9]]
    paths = []
    for name, head in (("base", [0.1, 0.1, 0.2, 0.2]), ("other", [0.2, 0.4, 0.2, 0.2])):
        p = tmp_path / name / "metrics.json"
        p.parent.mkdir()
        p.write_text(json.dumps({"groups": {"0.9": dict(displacement=disp, pos_err=[0.1] * 4, heading_err=head,
                                                         fell=[0] * 4)}}))
        paths.append(str(p))
    assert pair_evals.main([*paths, "--by-turn", "0", "0.5", "1"]) == 0
    out = capsys.readouterr().out
    # first band: heading differences +0.1, +0.3 (mean 0.2, se 0.1); second: 0, 0 (se 0, no ratio)
    assert "  |dyaw| 0-0.5 rad: 2 robots, position +0.0000 (0.0000) m, heading +0.2000 (0.1000) rad [+2.0 se]" in out
    assert "  |dyaw| 0.5-1 rad: 2 robots, position +0.0000 (0.0000) m, heading +0.0000 (0.0000) rad [+nan se]" in out
    assert pair_evals.main([*paths, "--by-turn", "1"]) == 2
    assert "--by-turn: expected at least two increasing edges" in capsys.readouterr().err
