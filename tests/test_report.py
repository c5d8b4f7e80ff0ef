import json

from sensei.report.markdown import write_report
from sensei.report.plots import interaction_totals


def _fake_run(path, counts, returns):
    path.mkdir(parents=True)
    with open(path / "episodes.jsonl", "w") as fh:
        for i, (c, r) in enumerate(zip(counts, returns)):
            fh.write(json.dumps({"env_steps": 100 * (i + 1), "return": r, "length": 100,
                                 "interactions/key": c, "interactions/door": c // 2}) + "\n")
        fh.write('{"env_steps": 9')  # a torn last line, as a kill leaves it
    return path

def test_report_counts_and_plots(tmp_path):
    runs = {
        "sensei": [_fake_run(tmp_path / "s0", [1, 2, 3], [0, 0, 1]), _fake_run(tmp_path / "s1", [3, 3, 3], [0, 1, 1])],
        "p2e": [_fake_run(tmp_path / "p0", [0, 1, 0], [0, 0, 0])],
    }
    assert interaction_totals(tmp_path / "s0") == {"key": 6, "door": 2}
    report = write_report(runs, tmp_path / "report", title="t")
    text = report.read_text()
    assert "| sensei | 2 | 6 | 2.5 ± 0.5 | 7.5 ± 1.5 |" in text
    assert "| p2e | 1 | 3 | 0.0 | 1.0 |" in text  # one seed: no "± 0.0" spread
    for png in ("interactions.png", "task_reward.png"):
        data = (tmp_path / "report" / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
        assert f"({png})" in text
