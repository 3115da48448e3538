"""The wide perception bench's bookkeeping: which demos, what is expected, how failures and conditions are named."""

from __future__ import annotations

import pytest

from benchmarks.wide import bundle_path, demo_list, expected_windows, judge, per_condition
from studio.errors import SettingsError
from studio.synth.conditions import TEST_SEEDS, TUNING_SEEDS, Conditions

N = 12


def _gt(windows, interaction="grasp", **cond) -> dict:
    box = [10.0, 10.0, 50.0, 50.0]
    c = Conditions("pick_place", 2001, interaction=interaction, **cond).to_json()
    return {"task": "pick_place", "seed": 2001, "frames": N, "contact_windows": windows, "interaction": interaction,
            "conditions": c, "hand_box": [box] * N, "object_box": [box] * N,
            "grasp_point_world": [[0.0, 0.0, 1.0]] * N, "tags": [[] for _ in range(N)], "tongs": None}


def _result(windows, cues=(), contacts=()) -> dict:
    box = [10.0, 10.0, 50.0, 50.0]
    return {"contact_windows": windows, "hand_boxes": [box] * N, "object_boxes": [box] * N, "tags": None,
            "trajectory": {"frames": list(range(N)), "world": [[0.0, 0.0, 1.003]] * N},
            "signals": {"window_cues": list(cues), "contacts": list(contacts)}}


def test_demo_list_uses_test_seeds_only():
    demos = demo_list(60)
    assert len(demos) == 60 and sum(t == "box_open" for t, _ in demos) == 20
    assert all(s in TEST_SEEDS and s not in TUNING_SEEDS for _, s in demos)
    with pytest.raises(SettingsError, match="--demos"):
        demo_list(0)
    tuning = demo_list(30, tuning=True)          # --tuning: the tuning seeds, never a test seed
    assert len(tuning) == 30 and all(s in TUNING_SEEDS and s not in TEST_SEEDS for _, s in tuning)
    assert tuning[0] == ("pick_place", TUNING_SEEDS.start)


def test_cache_path_names_task_seed_size(monkeypatch, tmp_path):
    monkeypatch.setenv("STUDIO_CACHE_DIR", str(tmp_path))
    p = bundle_path("box_open", 2003, 90, 640, 480)
    assert p.parent == tmp_path / "synth" and p.name.startswith("box_open_2003_90f_640x480_wide")


def test_push_and_pass_expect_no_window():
    assert expected_windows(_gt([[3, 6]])) == [[3, 6]]
    assert expected_windows(_gt([[3, 6]], "push")) == [] and expected_windows(_gt([], "pass")) == []


def test_judge_on_time_grasp():
    r = judge(_result([[3, 7]]), _gt([[3, 6]]))
    assert r["windows_ok"] and r["timing_ok"] and r["failures"] == [] and r["worst"] == 1
    assert r["trajectory_rms_m"] == pytest.approx(0.003)


def test_judge_names_failures_with_their_cue():
    late = judge(_result([[8, 11]], cues=[{"window": [8, 11], "cue": "proximity", "confidence": 0.4}]), _gt([[3, 10]]))
    assert late["windows_ok"] and not late["timing_ok"]
    assert "start +5" in late["failures"][0] and "cue proximity, confidence 0.40" in late["failures"][0]
    push = judge(_result([[3, 6]], cues=[{"window": [3, 6], "cue": "boxes:overlap", "confidence": None}]),
                 _gt([[3, 6]], "push"))
    assert not push["windows_ok"] and push["extra"] == 1 and "extra window [3, 6] (cue boxes:overlap)" in push["failures"][0]
    missed = judge(_result([], contacts=[{"window": [2, 7], "kind": "push", "cue": "proximity"}]), _gt([[3, 6]]))
    assert missed["windows_missed"] == 1 and "judged a push [2, 7]" in missed["failures"][0]


def test_per_condition_puts_the_worst_first():
    good = judge(_result([[3, 6]]), _gt([[3, 6]], shape="cup"))
    bad = judge(_result([]), _gt([[3, 6]], elevation_deg=80.0))
    assert "cup" in good["conditions"] and "steep_camera" in bad["conditions"] and "cup" not in bad["conditions"]
    table = per_condition([good, bad, good])
    assert [c["condition"] for c in table][:2] == ["all", "steep_camera"]
    assert {c["condition"]: c["windows_ok"] for c in table}["cup"] == 1.0
    assert table[0]["demos"] == 3 and table[0]["missed"] == 1 and table[1]["windows_ok"] == 0
