"""benchmarks/ppo_health.py: each window's medians come from that window's updates, per role, and a
metric a run lacks reads as '-'."""

import json
import sys

from tests.league_db.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import ppo_health  # noqa: E402


def test_windows_take_their_own_medians_and_missing_metrics_read_as_a_dash(tmp_path, capsys, monkeypatch):
    for role in ("predator", "prey"):
        d = tmp_path / f"learner_{role}"
        d.mkdir()
        rows = [{"update_step": i + 1, f"{role}/ppo/approx_kl": 0.2 if i < 3 else 0.01,
                 f"{role}/ppo/clip_fraction": 0.5, f"planar_speed/{role}": float(i)} for i in range(6)]
        d.joinpath("metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    monkeypatch.setattr(sys, "argv", ["ppo_health.py", str(tmp_path), "--window", "3"])
    ppo_health.main()
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| 1 |") or line.startswith("| 4 |")]
    assert len(lines) == 4  # two windows for each role
    first, second = lines[0].strip("| ").split(" | "), lines[1].strip("| ").split(" | ")
    assert first[1] == "0.200" and second[1] == "0.010"  # approx_kl, window by window
    assert first[3] == "-"  # behaviour_kl: absent from this run
    assert first[6] == "1.000" and second[6] == "4.000"  # speed medians of updates 1-3 and 4-6


def test_a_window_shows_its_largest_kl_its_early_stops_and_its_own_dropped_updates():
    # A median hides a runaway's first updates; the window's max, NaN included, does not. The
    # dropped count is a running one in the metrics, so a window reports only its own.
    rows = [{"prey/ppo/approx_kl": kl, "prey/ppo/early_stopped": stopped, "updates_rejected_non_finite": dropped}
            for kl, stopped, dropped in ((0.01, 0.0, 2), (0.45, 1.0, 2), (0.02, 1.0, 5))]
    medians = ppo_health.window_medians(rows, "prey", dropped_before=2)
    assert medians["approx_kl"] == 0.02 and medians["kl_max"] == 0.45
    assert medians["early_stopped"] == 2 / 3
    assert medians["non_finite"] == 3
    assert medians["mean_past_1"] is None  # a run from before the metric
    rows[0]["prey/ppo/mean_past_1"], rows[1]["prey/ppo/mean_past_1"] = 0.6, 0.8
    assert ppo_health.window_medians(rows, "prey")["mean_past_1"] == 0.7
    rows[2]["prey/ppo/approx_kl"] = float("nan")
    assert ppo_health.window_medians(rows, "prey")["kl_max"] != ppo_health.window_medians(rows, "prey")["kl_max"]  # NaN
    assert ppo_health.window_medians(rows[:1], "predator")["kl_max"] is None  # nothing for that role


def test_the_learning_rate_column_shows_each_windows_median_rate(tmp_path, capsys, monkeypatch):
    # An adaptive run's rate moves update by update; a run from before the metric reads '-'.
    for role, rates in (("predator", [5e-4, 5e-4, 2e-4, 1e-5]), ("prey", None)):
        d = tmp_path / f"learner_{role}"
        d.mkdir()
        rows = [{"update_step": i + 1, **({f"{role}/ppo/learning_rate": rates[i]} if rates else {})} for i in range(4)]
        d.joinpath("metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    monkeypatch.setattr(sys, "argv", ["ppo_health.py", str(tmp_path), "--window", "2"])
    ppo_health.main()
    out = capsys.readouterr().out
    header = next(line for line in out.splitlines() if line.startswith("| first update"))
    assert header.strip("| ").split(" | ")[-1] == "learning rate"
    cells = [line.strip("| ").split(" | ")[-1] for line in out.splitlines() if line.startswith(("| 1 |", "| 3 |"))]
    assert cells == ["5.00e-04", "1.05e-04", "-", "-"]
