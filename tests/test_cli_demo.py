"""`precrash demo` (the README's main job) end to end on a few episodes: every row runs and is reported."""

import json

from precrash_cli.main import DEMO_ROWS, main


def test_demo_runs_every_row_and_writes_its_episodes(tmp_path, capsys):
    out = tmp_path / "demo.json"
    assert main(["demo", "--episodes", "3", "--workers", "1", "--no-progress", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    rows = [line.split() for line in text.splitlines() if line.startswith("PreCrash-")]
    assert [(r[0], r[1], r[2]) for r in rows] == [(env, sensor, perception) for env, sensor, perception, _ in DEMO_ROWS]
    runs = json.loads(out.read_text())["runs"]
    assert set(runs) == {f"{env}/{sensor}/{perception}" for env, sensor, perception, _ in DEMO_ROWS}
    for env, sensor, perception, share in DEMO_ROWS:
        assert len(runs[f"{env}/{sensor}/{perception}"]["episodes"]) == max(1, round(share * 3))
    # ground truth on the corner radars: every Overlap episode collides and the TTC rule fires in the window
    overlap = next(r for r in rows if r[:3] == ["PreCrash-Overlap-v0", "srr", "oracle"])
    episodes, collisions, in_window = int(overlap[3]), int(overlap[4]), float(overlap[6])
    assert episodes == collisions == 3 and in_window == 100.0
